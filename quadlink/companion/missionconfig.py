"""The mission's settings: timeouts, retries, rates and fallbacks (all in seconds, hertz, metres)."""
from __future__ import annotations

import math
from dataclasses import dataclass

TELEMETRY_MAX_HZ = 250.0
RATE_MIN_HZ, RATE_MAX_HZ = 10.0, 500.0
# The setpoint levels (quadlink.companion.setpoints encodes each)
SETPOINT_LEVELS = ("rates", "attitude", "torque", "position")
# The one take-off altitude default (`fly`, `identify`, FlyConfig, MissionConfig) [m above home]:
# 2 m, what `quadlink fly` has always climbed to, clear of the ground effect (about a rotor
# diameter, a few decimetres) with room below a hover that swings by decimetres while it is
# learnt, and under PX4's own MIS_TAKEOFF_ALT default of 2.5 m.
TAKEOFF_ALT_M = 2.0
# Parameters only the bundled vehicle serves (or, for QL_LOCKSTEP, may serve one day): asked
# for once, without retries, and their absence is not worth a warning.
OPTIONAL_PARAMS = ("QL_LOCKSTEP", "QL_LOCKSTEP_HZ", "QL_MASS_KG", "QL_ROT_MAX", "QL_KP", "QL_CD",
                   "QL_ARM_M")


@dataclass(frozen=True)
class MissionConfig:
    takeoff_alt_m: float = TAKEOFF_ALT_M
    duration_s: float = 30.0  # trajectory time flown in offboard
    hold_s: float = 2.0
    # In the hold, slower than this sideways the vehicle has braked: an autopilot whose hold
    # aims at a predicted braking point (PX4) is told to hold where the vehicle is instead.
    hold_settled_m_s: float = 0.2
    hold_braked_s: float = 0.3  # ... or its speed has not fallen for this long
    hold_braked_max_m_s: float = 0.5  # ... and is no faster than this
    rate_hz: float = 100.0  # setpoint rate: message intervals and the lockstep step
    priming_s: float = 0.5  # stream setpoints this long (and >= priming_min setpoints) first
    priming_min: int = 10
    want_lockstep: bool = True  # use lockstep when the vehicle offers it
    param_retry_s: float = 0.3
    param_attempts: int = 4
    command_retry_s: float = 0.5
    command_attempts: int = 5
    # A cold autopilot needs tens of seconds for its estimator (ArduCopter ~40 s after boot,
    # PX4 SITL 31-37 s): preflight waits this long, saying what is missing every progress_s.
    preflight_timeout_s: float = 90.0
    preflight_progress_s: float = 5.0
    stream_retry_s: float = 5.0  # ask again for telemetry that has not come (a booting autopilot)
    version_wait_s: float = 3.0  # for AUTOPILOT_VERSION before going on without it
    arm_retry_s: float = 5.0  # a refused arm is asked again (until preflight_timeout_s from the start)
    setpoint: str = "rates"  # the setpoint level, checked against the autopilot's version
    takeoff_timeout_s: float = 20.0
    landing_timeout_s: float = 60.0
    landed_hold_s: float = 1.0  # EXTENDED_SYS_STATE ON_GROUND this long: landed
    disarm_retry_s: float = 2.0  # a refused disarm is asked again while on the ground
    disarm_timeout_s: float = 20.0  # still armed this long after landing: give up
    telemetry_fresh_s: float = 0.5  # preflight: telemetry must be newer than this
    # Fallbacks when the autopilot does not serve the parameter (the loop says which was used).
    hover_thrust_fallback: float = math.nan  # NaN: the model's m g / F_max
    offboard_loss_s: float = 1.0
    extra_params: tuple = OPTIONAL_PARAMS
    # Divergence guard: a tracking error above this in offboard aborts to hold and land (exit 7).
    # The default is metrics.DIVERGED_ERROR_M, where a flight counts as diverged; inf: off.
    max_error_m: float = 5.0
    # telemetry older than this many setpoint periods (>= 25 ms): the last safe setpoint repeated
    stale_periods: float = 4.0
    # When True, preflight also waits for `Mission.loop_ready()`: the loop sets itself up
    # (thrust scale, lockstep probe) from the parameters before anything is armed.
    wait_for_loop: bool = False
    # May the companion change the autopilot's parameters the flight depends on (ArduPilot:
    # GUID_OPTIONS bit 3)? Each write is read back before anything is armed.
    allow_param_write: bool = False

    def __post_init__(self):
        if self.setpoint not in SETPOINT_LEVELS:
            raise ValueError(f"unknown setpoint level {self.setpoint!r}; valid: {', '.join(SETPOINT_LEVELS)}")
        if not (RATE_MIN_HZ <= self.rate_hz <= RATE_MAX_HZ):
            raise ValueError(f"rate_hz must be in [{RATE_MIN_HZ:g}, {RATE_MAX_HZ:g}] Hz, not {self.rate_hz!r}")
        if not (self.duration_s > 0 and math.isfinite(self.duration_s)):
            raise ValueError(f"duration_s must be a positive number of seconds, not {self.duration_s!r}")
        if not (0.3 <= self.takeoff_alt_m <= 50.0):
            raise ValueError(f"takeoff_alt_m must be in [0.3, 50] m, not {self.takeoff_alt_m!r}")
        for name in ("hold_s", "priming_s"):
            if not (0.0 <= getattr(self, name) < math.inf):
                raise ValueError(f"{name} must be a finite number of seconds >= 0, not {getattr(self, name)!r}")
        if not (0.0 < self.preflight_timeout_s < math.inf):
            raise ValueError(f"preflight_timeout_s must be a finite number of seconds > 0, "
                             f"not {self.preflight_timeout_s!r}")
        if not (self.max_error_m > 0):
            raise ValueError(f"max_error_m must be a positive number of metres, not {self.max_error_m!r}")


@dataclass
class ParamValue:
    value: float
    source: str  # "autopilot" or "config"
