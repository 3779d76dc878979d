"""A vehicle profile: what `quadlink identify` learnt, in one TOML file that `quadlink fly
--profile` flies with (docs/identify.md).

Loaded by the project's validated loader (quadlink.base.config): an unknown or missing key, a
value of the wrong type, a NaN or a negative delay stops with the file, the key's line and
the fix. Every table is required: a profile is written whole by `identify` or not at all.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

from quadlink.base.config import CONFIG_DIR, ConfigError, build_dataclass, load_toml, named_or_path, suggest, where

FORMAT = 1
AUTOPILOTS = ("PX4", "ArduPilot")  # quadlink.companion.profiles' names


def _non_negative(rec, names, why="a time cannot be negative") -> None:
    for name in names:
        v = getattr(rec, name)
        if v < 0:
            raise ValueError(f"{name} = {v!r} is negative ({why}): run `quadlink identify` again "
                             f"or give a value >= 0")


@dataclass(frozen=True)
class Provenance:
    format: int = FORMAT
    autopilot: str = ""        # the companion's profile of it: "PX4" or "ArduPilot"
    version: str = ""          # its AUTOPILOT_VERSION ("" if it did not say)
    bundled: bool = False      # the bundled vehicle (quadlink sim)
    date: str = ""             # UTC, ISO 8601
    quadlink: str = ""         # the quadlink version that identified it
    controller: str = ""       # the law that held the hover during identification
    offboard_s: float = 0.0    # time in offboard (the excitation and the legs) [s]
    max_distance_m: float = 0.0  # furthest from the start the estimate went [m]

    def __post_init__(self):
        if self.format != FORMAT:
            raise ValueError(f"format {self.format} is not this quadlink's profile format {FORMAT}: "
                             f"run `quadlink identify` again")
        if self.autopilot not in AUTOPILOTS:
            raise ValueError(f"autopilot {self.autopilot!r} is not one the companion flies: "
                             f"{' or '.join(map(repr, AUTOPILOTS))}")
        _non_negative(self, ("offboard_s", "max_distance_m"), "a duration or distance")


@dataclass(frozen=True)
class Hover:
    thrust: float = 0.0           # normalised thrust that holds the vehicle's weight
    accel_gain_m_s2: float = 0.0  # vertical acceleration per unit of normalised thrust
    delay_s: float = 0.0          # thrust command -> acceleration dead time
    lag_s: float = 0.0            # ... and first-order lag (the motors)
    r2: float = 0.0
    nrmse: float = 0.0
    samples: int = 0

    def __post_init__(self):
        if not (0.02 <= self.thrust <= 0.98):
            raise ValueError(f"thrust = {self.thrust!r} is not a normalised hover thrust in [0.02, 0.98]")
        _non_negative(self, ("delay_s", "lag_s", "accel_gain_m_s2", "nrmse", "samples"))


@dataclass(frozen=True)
class Axis:
    delay_s: float = 0.0      # rate setpoint -> measured body rate dead time
    tau_s: float = 0.0        # first-order lag (the slower of two when order 2)
    tau2_s: float = 0.0       # the faster lag (0: first order)
    gain: float = 0.0         # measured rate per commanded rate, steady state
    limit_rad_s: float = 0.0  # the autopilot's rate limit (0: it has none, or did not say)
    limit_source: str = ""    # the parameter it was read from
    r2: float = 0.0
    nrmse: float = 0.0
    samples: int = 0

    def __post_init__(self):
        _non_negative(self, ("delay_s", "tau_s", "tau2_s", "limit_rad_s", "nrmse", "samples"))


@dataclass(frozen=True)
class Drag:
    x_per_s: float = 0.0  # kf/m along NWU x: deceleration per unit speed [1/s]
    y_per_s: float = 0.0
    z_per_s: float = 0.0
    bias_x_m_s2: float = 0.0  # a steady push with no speed (wind, trim) [m/s^2]
    bias_y_m_s2: float = 0.0
    bias_z_m_s2: float = 0.0
    speed_m_s: float = 0.0    # RMS speed of the legs it was measured on
    r2_x: float = 0.0
    r2_y: float = 0.0
    r2_z: float = 0.0
    samples: int = 0

    def __post_init__(self):
        _non_negative(self, ("x_per_s", "y_per_s", "z_per_s", "speed_m_s", "samples"), "drag cannot be negative")


@dataclass(frozen=True)
class Estimate:
    velocity_lag_s: float = 0.0     # the velocity estimate's lag behind d(position)/dt (< 0: leads)
    velocity_rms_m_s: float = 0.0   # their disagreement after that lag
    velocity_slow_m_s: float = 0.0  # ... its part slower than 1 s
    wander_rms_m: float = 0.0       # the position estimate's wander
    wander_below_0p1_hz_m: float = 0.0
    wander_0p1_to_1_hz_m: float = 0.0
    wander_1_to_10_hz_m: float = 0.0
    source: str = ""                # "truth" (the simulator's) or "velocity" (against itself)
    samples: int = 0

    def __post_init__(self):
        if self.source not in ("truth", "velocity"):
            raise ValueError(f"source {self.source!r}: 'truth' or 'velocity'")


@dataclass(frozen=True)
class Loop:
    """The `fly` options that follow (each a flag of `quadlink fly` that overrides it)."""
    rate_loop_delay_s: float = 0.0         # --rate-loop-delay
    rate_loop_tau_s: float = 0.02          # --rate-loop-tau
    position_delay_s: float = 0.0          # --position-delay
    velocity_from_position_s: float = 0.0  # --velocity-from-position (0: off)
    track_integral_per_s: float = 0.0      # --track-integral (0: off)
    hover_thrust: float = 0.0              # believed instead of the autopilot's parameter
    rotor_limits: bool = True              # false: --no-rotor-limits (the autopilot allocates)
    rate_limit_rad_s: float = 0.0          # body-rate setpoint limit (0: the fly default)

    def __post_init__(self):
        _non_negative(self, ("rate_loop_delay_s", "rate_loop_tau_s", "position_delay_s",
                             "velocity_from_position_s", "track_integral_per_s", "rate_limit_rad_s"))
        for name in ("rate_loop_delay_s", "rate_loop_tau_s", "position_delay_s"):
            if getattr(self, name) > 0.5:
                raise ValueError(f"{name} = {getattr(self, name)!r} s is beyond 0.5 s: not a rate loop or "
                                 f"estimate the companion can fly on")
        if not (0.05 <= self.hover_thrust <= 0.95):
            raise ValueError(f"hover_thrust = {self.hover_thrust!r} is not a normalised thrust in [0.05, 0.95]")


TABLES = {"provenance": Provenance, "hover": Hover, "roll": Axis, "pitch": Axis, "yaw": Axis,
          "drag": Drag, "estimate": Estimate, "loop": Loop}


@dataclass(frozen=True)
class Profile:
    provenance: Provenance
    hover: Hover
    roll: Axis
    pitch: Axis
    yaw: Axis
    drag: Drag
    estimate: Estimate
    loop: Loop
    # [gains.LAW]: the gains of each law that differ from configs/controllers.toml for this
    # vehicle's rate loop (quadlink.ident.gains), as a gains file holds them; may be empty
    gains: dict = dataclasses.field(default_factory=dict)

    def law_gains(self, law: str, switch: str | None = None):
        """The law's gains for this vehicle: configs/controllers.toml's with this profile's
        [gains.LAW] on top (the shipped ones when it has none)."""
        from quadlink.base.gains import load_gains
        base = load_gains(law, switch=switch)
        return dataclasses.replace(base, **self.gains.get(law, {}))


PROFILE_DIR = CONFIG_DIR / "profiles"  # shipped profiles (--profile NAME), written by `identify`


def load_profile(path: Path | str) -> Profile:
    """The profile in `path` (or NAME for configs/profiles/NAME.toml), validated whole;
    ConfigError naming file, key and fix."""
    path = named_or_path(path, PROFILE_DIR, "profile")
    raw = load_toml(path)
    for key in raw:
        if key not in TABLES and key != "gains":
            raise ConfigError(f"{where(path, key)}: unknown table{suggest(key, TABLES)}")
    parts = {}
    for name, cls in TABLES.items():
        if name not in raw:
            raise ConfigError(f"{path}: table [{name}] is missing: a profile is written whole by "
                              f"`quadlink identify`; run it again")
        table = raw[name]
        parts[name] = build_dataclass(cls, table, path, name)  # unknown keys, types, NaN, ranges
        missing = [f.name for f in dataclasses.fields(cls) if f.name not in table]
        if missing:
            raise ConfigError(f"{where(path, name)}: key '{name}.{missing[0]}' is missing: run "
                              f"`quadlink identify` again or add it")
    gains = raw.get("gains", {})
    if not isinstance(gains, dict):
        raise ConfigError(f"{where(path, 'gains')}: must be a table of [gains.LAW] tables")
    import controllers
    from quadlink.base.gains import load_gains
    checked = {}
    for law, table in gains.items():
        if law not in controllers.REGISTRY:
            raise ConfigError(f"{where(path, f'gains.{law}')}: unknown controller{suggest(law, controllers.REGISTRY)}")
        build_dataclass(type(load_gains(law)), table, path, f"gains.{law}", base=load_gains(law))
        checked[law] = {k: tuple(v) if isinstance(v, list) else v for k, v in table.items()}
    return Profile(**parts, gains=checked)


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"a profile value is not finite ({v!r})")
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    return '"' + str(v).replace("\\", "\\\\").replace('"', '\\"') + '"'


def dump_profile(p: Profile, header: str = "") -> str:
    lines = [f"# {ln}" if ln else "#" for ln in header.splitlines()]
    for name in TABLES:
        rec = getattr(p, name)
        lines += ["", f"[{name}]"]
        lines += [f"{f.name} = {_value(getattr(rec, f.name))}" for f in dataclasses.fields(rec)]
    for law, table in p.gains.items():
        lines += ["", f"[gains.{law}]"] + [f"{k} = {_value(v)}" for k, v in table.items()]
    return "\n".join(lines).lstrip("\n") + "\n"


def write_profile(p: Profile, path: Path | str, header: str = "") -> None:
    """Written whole (a temporary file renamed): a reader never sees half a profile."""
    path = Path(path)
    text = dump_profile(p, header)
    load_check = path.with_name(path.name + ".tmp")
    load_check.write_text(text)
    load_profile(load_check)  # what is written must load
    load_check.replace(path)
