"""What a flight is asked to do (`FlyConfig`, built by `quadlink fly` or a test) and what it
hands back (`FlightResult`)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from controllers.params import ModelParams

from quadlink.companion.hover import HoverLearnConfig
from quadlink.companion.missionconfig import TAKEOFF_ALT_M
from quadlink.companion.outcome import Outcome
from quadlink.companion.predict import PredictConfig
from quadlink.companion.setpoints import SETPOINT_LEVELS
from quadlink.companion.truth import TRUTH_MODES
from quadlink.mavlink.link import DEFAULT_URL

RATE_MIN_HZ, RATE_MAX_HZ = 10.0, 500.0
TRIM_MAX_PER_S = 2.0  # the trim loop stays below the laws' position loop (c0 = 2 1/s)


@dataclass
class FlyConfig:
    """Everything `quadlink fly` needs; tests build one directly."""

    trajectory: object
    trajectory_name: str
    model: ModelParams
    url: str = DEFAULT_URL
    controller: str = "absmc-ext"
    scenario: object | None = None  # quadlink.offline.scenarios.Scenario, for metrics and the truth
    setpoint: str = "rates"
    rate_hz: float = 100.0
    duration_s: float = 30.0
    steady_from_s: float = 10.0
    takeoff_alt_m: float = TAKEOFF_ALT_M
    hold_s: float = 2.0
    log_dir: Path | None = None
    connect_timeout_s: float = 5.0
    # A cold autopilot's estimator takes tens of seconds (ArduCopter ~40 s, PX4 SITL 31-37 s).
    preflight_timeout_s: float = 90.0
    signing_key: bytes | None = None
    switch: str | None = None
    gains_path: Path | None = None
    use_lockstep: bool = True
    allow_param_write: bool = False  # ArduPilot: set GUID_OPTIONS bit 3 (read back) instead of stopping
    controller_obj: object | None = None  # a ready controller (tests' stand-ins)
    hover_thrust_fallback: float | None = None  # None: m g / F_max of the model
    offboard_loss_fallback_s: float = 1.0
    stale_periods: float = 4.0
    # Latency compensation (quadlink.companion.predict; docs/companion.md): real time only.
    predict: PredictConfig = field(default_factory=PredictConfig)
    # The hover thrust learned in flight (quadlink.companion.hover; off: the autopilot's parameter)
    hover_learn: HoverLearnConfig = field(default_factory=HoverLearnConfig)
    # > 0: the velocity's slow part taken from the position over this time constant [s]
    # (quadlink.companion.velocity; 0: the autopilot's velocity as it is)
    velocity_from_position_s: float = 0.0
    # > 0: an integral loop around the law, gain [1/s]: the law is given the reference shifted
    # until the vehicle sits on it (quadlink.companion.trim; 0: off)
    track_integral_per_s: float = 0.0
    # Body-rate setpoint limit when the autopilot serves no QL_SP_RATE_MAX (220 deg/s: PX4's
    # MC_ROLLRATE_MAX default; the autopilot's own limits are named, not read)
    rate_limit_fallback_rad_s: float = math.radians(220.0)
    status: object | None = None  # callable(dict) ~4 times a second of wall time
    notice: object | None = None  # callable(text, level)
    handle_signals: bool = True
    mission_overrides: dict = field(default_factory=dict)
    # Divergence guard: a tracking error above this in offboard aborts to hold and land (exit 7).
    # The default is metrics.DIVERGED_ERROR_M, where a flight counts as diverged; inf: off.
    max_error_m: float = 5.0
    # The simulator's ground truth (HIL_STATE_QUATERNION) beside the estimate, for the log and
    # the metrics only (quadlink.companion.truth): "auto" asks and uses it if it comes; "off"
    truth: str = "auto"
    # From an identified profile (quadlink.ident.profile; `fly --profile`): the hover thrust
    # believed instead of the autopilot's parameter, the body-rate limit instead of the
    # fallback, and the autopilot type it was identified on (another one stops the flight).
    hover_thrust: float | None = None
    rate_limit_rad_s: float | None = None
    profile_autopilot: str | None = None
    profile_path: str | None = None
    # Identification: also read the autopilot's own rate limits (ATC_RATE_*_MAX, MC_*RATE_MAX),
    # and a check of each tracked position (`guard(pos, now) -> reason or None`: abort to hold).
    read_rate_limits: bool = False
    guard: object | None = None

    def __post_init__(self):
        if not (self.max_error_m > 0):
            raise ValueError(f"--max-error must be a positive number of metres, not {self.max_error_m!r}")
        if self.truth not in TRUTH_MODES:
            raise ValueError(f"--truth must be one of {', '.join(TRUTH_MODES)}, not {self.truth!r}")
        if self.setpoint not in SETPOINT_LEVELS:
            raise ValueError(f"unknown setpoint level {self.setpoint!r}; valid: {', '.join(SETPOINT_LEVELS)}")
        if not (RATE_MIN_HZ <= self.rate_hz <= RATE_MAX_HZ):
            raise ValueError(f"--rate must be in [{RATE_MIN_HZ:g}, {RATE_MAX_HZ:g}] Hz, not {self.rate_hz:g}")
        if not (self.duration_s > 0 and math.isfinite(self.duration_s)):
            raise ValueError(f"--duration must be a positive number of seconds, not {self.duration_s!r}")
        if not (0.3 <= self.takeoff_alt_m <= 50.0):
            raise ValueError(f"--takeoff-alt must be in [0.3, 50] m, not {self.takeoff_alt_m!r}")
        if not (0.0 <= self.hold_s < math.inf):
            raise ValueError(f"--hold must be a finite number of seconds >= 0, not {self.hold_s!r}")
        if not (0.0 < self.preflight_timeout_s < math.inf):
            raise ValueError(f"--preflight-timeout must be a finite number of seconds > 0, "
                             f"not {self.preflight_timeout_s!r}")
        if not (math.isfinite(self.track_integral_per_s) and 0.0 <= self.track_integral_per_s <= TRIM_MAX_PER_S):
            raise ValueError(f"--track-integral: {self.track_integral_per_s!r} is not a gain in "
                             f"[0, {TRIM_MAX_PER_S:g}] 1/s (0 turns it off; 0.5 suits the bundled "
                             f"position gains, docs/autopilots.md)")
        if self.hover_thrust is not None and not (0.05 <= self.hover_thrust <= 0.95):
            raise ValueError(f"hover_thrust must be a normalised thrust in [0.05, 0.95], not {self.hover_thrust!r}")
        if self.rate_limit_rad_s is not None and not (0.1 <= self.rate_limit_rad_s <= 50.0):
            raise ValueError(f"rate_limit_rad_s must be in [0.1, 50] rad/s, not {self.rate_limit_rad_s!r}")
        if not (0.0 < self.connect_timeout_s < math.inf):
            raise ValueError(f"--connect-timeout must be a finite number of seconds > 0, "
                             f"not {self.connect_timeout_s!r}")


@dataclass
class FlightResult:
    outcome: Outcome
    reason: str
    metrics: dict | None
    log: dict | None
    log_dir: Path | None
    lockstep: bool
    loop: dict
    events: list
    link: dict | None = None  # frames not believed, by cause (quadlink.mavlink.link.Link.drops)
    autopilot: dict | None = None  # profile, version (AUTOPILOT_VERSION), system and component id

    @property
    def exit_code(self) -> int:
        return self.outcome.exit_code
