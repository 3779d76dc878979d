"""What a flight is asked to do (`FlyConfig`, built by `quadlink fly`, `identify` or a test) and
what it hands back (`FlightResult`).

FlyConfig is nested: one frozen dataclass per concern holds each of its values' one default and
checks them in its `__post_init__` (ValueError naming the key). The sections a TOML file may set
(`quadlink fly --config FILE`, a profile's loop choices, the flags) are `SECTIONS`; what is
left at the top is the flight's objects (the trajectory, the model the laws are told, hooks),
which no file names. `overlay(cfg, {"section": {"key": value}})` replaces values, checked again;
`load_overlay(path)` reads a file of that shape through quadlink.base.config (an unknown key, a
wrong type or a NaN stops with the file, the key's line and the fix). docs/companion.md.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

from controllers.params import ModelParams

from quadlink.base.config import ConfigError, build_dataclass, load_toml, suggest, where
from quadlink.companion.hover import HoverLearnConfig
from quadlink.companion.missionconfig import MissionConfig
from quadlink.companion.outcome import Outcome
from quadlink.companion.predict import PredictConfig
from quadlink.companion.truth import TRUTH_MODES
from quadlink.mavlink.link import DEFAULT_URL

TRIM_MAX_PER_S = 2.0  # the trim loop stays below the laws' position loop (c0 = 2 1/s)


@dataclass(frozen=True)
class LinkConfig:
    url: str = DEFAULT_URL
    connect_timeout_s: float = 5.0  # for the autopilot's heartbeat [s]
    # MAVLink 2 signing key (32 bytes), read from its file by `--signing-key FILE`; None: unsigned
    signing_key: bytes | None = None

    def __post_init__(self):
        # (the URL's form is checked where it is connected to, and by the CLI before that: tests
        # and the demo hold a placeholder until the port is known)
        if not (0.0 < self.connect_timeout_s < math.inf):
            raise ValueError(f"connect_timeout_s must be a finite number of seconds > 0, "
                             f"not {self.connect_timeout_s!r}")
        if self.signing_key is not None and not isinstance(self.signing_key, bytes):
            raise ValueError("signing_key is not written in a file: give the key file with "
                             "--signing-key FILE (quadlink keygen makes one)")


@dataclass(frozen=True)
class LawConfig:
    controller: str = "absmc-ext"
    switch: str = ""  # the sliding-mode switch (tanh, sign) of absmc and absmc-ext; "": the law's own
    gains: str = ""   # a gains NAME or FILE (quadlink.base.gains); "": configs/controllers.toml

    def __post_init__(self):
        if self.switch not in ("", "tanh", "sign"):
            raise ValueError(f"switch must be tanh or sign, not {self.switch!r}")


@dataclass(frozen=True)
class CompensationConfig:
    """What the loop is told about a real vehicle beyond the model (docs/autopilots.md); each
    off by default, so the bundled vehicle's flights are the paper's."""
    # > 0: the velocity's slow part taken from the position over this time constant [s]
    # (quadlink.companion.velocity; 0: the autopilot's velocity as it is)
    velocity_from_position_s: float = 0.0
    # > 0: an integral loop around the law, gain [1/s]: the law is given the reference shifted
    # until the vehicle sits on it (quadlink.companion.trim; 0: off)
    track_integral_per_s: float = 0.0
    # > 0: the hover thrust believed instead of the autopilot's parameter (an identified one)
    hover_thrust: float = 0.0
    # > 0: the body-rate setpoint limit [rad/s] (an identified one); 0: QL_SP_RATE_MAX, else
    # the fallback: 220 deg/s, PX4's MC_ROLLRATE_MAX default (the autopilot's own not read)
    rate_limit_rad_s: float = 0.0
    rate_limit_fallback_rad_s: float = math.radians(220.0)
    # false: the autopilot allocates (rate or attitude setpoints) and its rotors are not the
    # model's; the model's rotor range then neither cuts the laws' moments nor freezes adaptation
    rotor_limits: bool = True

    def __post_init__(self):
        if not (0.0 <= self.velocity_from_position_s <= 60.0):
            raise ValueError(f"velocity_from_position_s = {self.velocity_from_position_s!r} is not a "
                             f"time constant in [0, 60] s (0 turns it off)")
        if not (0.0 <= self.track_integral_per_s <= TRIM_MAX_PER_S):
            raise ValueError(f"track_integral_per_s = {self.track_integral_per_s!r} is not a gain in "
                             f"[0, {TRIM_MAX_PER_S:g}] 1/s (0 turns it off; 0.5 suits the bundled "
                             f"position gains, docs/autopilots.md)")
        if self.hover_thrust != 0.0 and not (0.05 <= self.hover_thrust <= 0.95):
            raise ValueError(f"hover_thrust must be a normalised thrust in [0.05, 0.95] (0: the "
                             f"autopilot's parameter), not {self.hover_thrust!r}")
        for name in ("rate_limit_rad_s", "rate_limit_fallback_rad_s"):
            v = getattr(self, name)
            if not (v == 0.0 and name == "rate_limit_rad_s") and not (0.1 <= v <= 50.0):
                raise ValueError(f"{name} must be in [0.1, 50] rad/s, not {v!r}")


@dataclass(frozen=True)
class LogConfig:
    # the flight's directory (flight.csv, flight.tlog, metrics.json, events.log), with time.strftime
    # fields filled when the config is made; "": no log
    dir: str = "quadlink-logs/fly-%Y%m%d-%H%M%S"
    # the simulator's ground truth (HIL_STATE_QUATERNION) beside the estimate, for the log and
    # the metrics only (quadlink.companion.truth): "auto" asks and uses it if it comes; "off"
    truth: str = "auto"

    def __post_init__(self):
        if isinstance(self.dir, Path) or self.dir is None:  # a Path (or None: no log) from code
            object.__setattr__(self, "dir", "" if self.dir is None else str(self.dir))
        if "%" in self.dir:
            object.__setattr__(self, "dir", time.strftime(self.dir))
        if self.truth not in TRUTH_MODES:
            raise ValueError(f"truth must be one of {', '.join(TRUTH_MODES)}, not {self.truth!r}")

    @property
    def path(self) -> Path | None:
        return Path(self.dir) if self.dir else None


# The sections a file (or a profile, or a flag) may set: name -> dataclass.
SECTIONS = {"link": LinkConfig, "mission": MissionConfig, "law": LawConfig,
            "compensation": CompensationConfig, "predict": PredictConfig,
            "hover_learn": HoverLearnConfig, "log": LogConfig}


@dataclass
class FlyConfig:
    """Everything a flight needs: the sections (each value's one default), and the objects."""

    trajectory: object
    trajectory_name: str
    model: ModelParams  # what the laws are told (the paper's vehicle unless told otherwise)
    link: LinkConfig = field(default_factory=LinkConfig)
    mission: MissionConfig = field(default_factory=MissionConfig)
    law: LawConfig = field(default_factory=LawConfig)
    compensation: CompensationConfig = field(default_factory=CompensationConfig)
    # Latency compensation (quadlink.companion.predict; docs/companion.md): real time only.
    predict: PredictConfig = field(default_factory=PredictConfig)
    # The hover thrust learned in flight (quadlink.companion.hover; off: the autopilot's parameter)
    hover_learn: HoverLearnConfig = field(default_factory=HoverLearnConfig)
    log: LogConfig = field(default_factory=LogConfig)
    scenario: object | None = None  # quadlink.offline.scenarios.Scenario, for metrics and the truth
    steady_from_s: float = 10.0  # the steady window of the metrics (the paper's: t >= 10 s)
    controller_obj: object | None = None  # a ready controller (identify's, a profile's, tests')
    status: object | None = None  # callable(dict) ~4 times a second of wall time
    notice: object | None = None  # callable(text, level)
    handle_signals: bool = True
    # From `fly --profile`: the autopilot type it was identified on (another one stops the
    # flight, naming the file)
    profile_autopilot: str | None = None
    profile_path: str | None = None
    # Identification: also read the autopilot's own rate limits (ATC_RATE_*_MAX, MC_*RATE_MAX),
    # and a check of each tracked position (`guard(pos, now) -> reason or None`: abort to hold).
    read_rate_limits: bool = False
    guard: object | None = None

    def __post_init__(self):
        for name, cls in SECTIONS.items():
            if not isinstance(getattr(self, name), cls):
                raise TypeError(f"FlyConfig.{name} must be a {cls.__name__}, not {getattr(self, name)!r}")
        if not self.compensation.rotor_limits:
            if self.mission.setpoint == "torque":
                raise ValueError("compensation.rotor_limits = false (--no-rotor-limits) under "
                                 "setpoint torque: the companion's moments are the ones the rotors "
                                 "must give; keep the rotor limits or send rates or attitude")
            if self.model.rotor_limits:
                self.model = dataclasses.replace(self.model, rotor_limits=False)


def overlay(cfg: FlyConfig, values: dict, path=None) -> FlyConfig:
    """`cfg` with {section: {key: value}} replaced, each section checked again. `path`: the file
    the values came from, named (with the key's line) in a ConfigError; None: a ValueError."""
    for key in values:
        if key not in SECTIONS:
            raise ConfigError(f"{where(path, key)}: unknown table{suggest(key, SECTIONS)}")
    parts = {}
    for name, table in values.items():
        base = getattr(cfg, name)
        if path is None:
            parts[name] = dataclasses.replace(base, **table)
        else:
            parts[name] = build_dataclass(SECTIONS[name], table, path, name, base=base)
    try:
        return dataclasses.replace(cfg, **parts)
    except ValueError as e:  # a check across sections
        if path is None:
            raise
        raise ConfigError(f"{path}: {e}") from None


def load_overlay(path: Path | str) -> dict:
    """A fly config file's {section: {key: value}}, each key checked against its section's type
    (the values are checked whole by `overlay`). Keys that only code sets are refused."""
    raw = load_toml(path)
    out = {}
    for name, table in raw.items():
        if name not in SECTIONS:
            raise ConfigError(f"{where(path, name)}: unknown table{suggest(name, SECTIONS)}")
        cls = SECTIONS[name]
        if not isinstance(table, dict):
            raise ConfigError(f"{where(path, name)}: must be a table ([{name}])")
        build_dataclass(cls, table, path, name)  # unknown keys, types, NaN, ranges
        for key in table:
            if not file_key(cls, key):
                raise ConfigError(f"{where(path, f'{name}.{key}')}: not set from a file: "
                                  f"{'give --signing-key FILE' if key == 'signing_key' else 'remove it'}")
        out[name] = table
    return out


def file_key(cls, key: str) -> bool:
    """Whether a file may set `cls.key`: values with a TOML type (not None, bytes, names)."""
    d = next(f for f in dataclasses.fields(cls) if f.name == key).default
    if isinstance(d, tuple):  # a file's lists are numbers (quadlink.base.config)
        return all(isinstance(x, float) for x in d)
    return isinstance(d, (bool, int, float, str))


def section_default(section: str, key: str):
    """The one default of `section.key` (for help texts)."""
    return next(f for f in dataclasses.fields(SECTIONS[section]) if f.name == key).default


def profile_overlay(prof, setpoint: str = "rates") -> dict:
    """A vehicle profile's loop choices (quadlink.ident.profile.Loop) as an overlay of FlyConfig's
    shape: the latency compensation, the estimate's options, the hover thrust and the rate limit.
    The rotors' limits come off where the autopilot allocates (not under torque setpoints,
    where the companion's moments are the rotors')."""
    lp = prof.loop
    comp = dict(velocity_from_position_s=lp.velocity_from_position_s,
                track_integral_per_s=lp.track_integral_per_s, hover_thrust=lp.hover_thrust,
                rate_limit_rad_s=lp.rate_limit_rad_s)
    if not lp.rotor_limits and setpoint != "torque":
        comp["rotor_limits"] = False
    return {"predict": dict(extra_s=lp.rate_loop_delay_s, rate_tau_s=lp.rate_loop_tau_s,
                            position_extra_s=lp.position_delay_s),
            "compensation": comp}


def profile_model(prof, model: ModelParams) -> ModelParams:
    """The model the laws are told with a profile's drag: kf = (kf/m) x the model's mass."""
    d = prof.drag
    return dataclasses.replace(model, kfx_n_s_m=d.x_per_s * model.mass_kg,
                               kfy_n_s_m=d.y_per_s * model.mass_kg, kfz_n_s_m=d.z_per_s * model.mass_kg)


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
