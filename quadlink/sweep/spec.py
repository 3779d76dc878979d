"""A sweep spec (configs/sweeps/*.toml): the base scenario, the controllers, how many flights,
a seed, and a distribution per uncertain quantity.

Validated on load like every other config: an unknown key, a bad distribution or an
impossible bound is an error that names the file, the line and the key, and what is valid.

    [sweep]
    name = "robustness"
    base_scenario = "disturbed_unknown_drag"   # a name in configs/scenarios or a .toml path
    controllers = ["bsc", "absmc", "absmc-ext", "pid"]
    flights = 1000
    seed = 2026

    [vary]
    mass_scale = { dist = "uniform", low = 0.8, high = 1.2 }
    drag_pos_scale = { dist = "loguniform", low = 1.0, high = 500.0 }
    control_rate_hz = { dist = "choice", values = [250, 500, 1000] }
    control_delay_s = 0.005                        # a plain number: fixed for every flight

    [vary.gains.absmc]
    eps_pos_m_s = { dist = "uniform", low = 0.5, high = 2.0 }   # a scale on the configured gain
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path

import controllers

from quadlink.base.config import CONFIG_DIR, ConfigError, load_toml, named_or_path, suggest, where
from quadlink.base.gains import GAINS_FILE
from quadlink.base.timing import check_control_rate, check_timing
from quadlink.offline.scenarios import VEHICLE_FILE, load_scenario

SWEEP_DIR = CONFIG_DIR / "sweeps"

# Each uncertain quantity: (lowest valid value, highest valid value, what it means). Scales
# multiply what the controllers are told (configs/vehicle.toml) or the base scenario's value.
QUANTITIES = {
    "mass_scale": (0.05, 20.0, "true mass = scale x the mass the controllers are told"),
    "inertia_scale": (0.05, 20.0, "true Ixx, Iyy, Izz = scale x the controllers' inertia"),
    "drag_pos_scale": (0.0, 1e6, "true kfx, kfy, kfz = scale x the controllers' position drag"),
    "drag_att_scale": (0.0, 1e6, "true kax, kay, kaz = scale x the controllers' attitude drag"),
    "disturbance_amp_scale": (0.0, 100.0, "x the base disturbance's sine amplitudes, gust values, random RMS"),
    "disturbance_offset_scale": (0.0, 100.0, "x the base disturbance's constant offsets and values"),
    "disturbance_freq_scale": (0.0, 100.0, "x the base disturbance's frequencies and bandwidth"),
    "noise_pos_m": (0.0, 10.0, "position measurement noise, standard deviation [m]"),
    "noise_vel_m_s": (0.0, 10.0, "velocity measurement noise, standard deviation [m/s]"),
    "noise_angle_rad": (0.0, 1.0, "angle measurement noise, standard deviation [rad]"),
    "noise_rate_rad_s": (0.0, 10.0, "angular-rate measurement noise, standard deviation [rad/s]"),
    "control_delay_s": (0.0, 1.0, "measurement-to-command delay [s]"),
    "control_rate_hz": (1.0, None, "controller rate [Hz], at most the base scenario's physics rate"),
    "initial_dx_m": (-100.0, 100.0, "start on the ground this far north of the origin [m]"),
    "initial_dy_m": (-100.0, 100.0, "start on the ground this far west of the origin [m]"),
    "trajectory_radius_scale": (0.0, 100.0, "x the base trajectory's radius (or size)"),
    "trajectory_speed_scale": (0.01, 100.0, "x the base trajectory's angular rate (faster laps)"),
}
GAIN_RANGE = (1e-6, 1000.0)  # a gain scale (a zero gain is no controller)

DISTRIBUTIONS = {
    "uniform": ("low", "high"),
    "truncnormal": ("mean", "std", "low", "high"),
    "loguniform": ("low", "high"),
    "choice": ("values",),
}

SWEEP_KEYS = {"name", "description", "base_scenario", "controllers", "flights", "seed",
              "duration_s", "steady_from_s", "success_steady_rms_m", "setpoint"}
TOP_KEYS = {"sweep", "vary"}
MAX_FLIGHTS = 10_000_000


@dataclass(frozen=True)
class Dist:
    """One distribution. kind: a key of DISTRIBUTIONS, or "fixed" (a plain number)."""

    kind: str
    low: float | None = None
    high: float | None = None
    mean: float | None = None
    std: float | None = None
    values: tuple = ()

    def to_json(self) -> dict:
        names = {"fixed": ("low",)}.get(self.kind, DISTRIBUTIONS.get(self.kind, ()))
        return {"dist": self.kind, **{n: getattr(self, n) for n in names}}


@dataclass(frozen=True)
class SweepSpec:
    name: str
    description: str
    base_scenario: str
    controllers: tuple[str, ...]
    flights: int
    seed: int
    vary: tuple[tuple[str, Dist], ...]  # (column, distribution), in file order
    duration_s: float | None = None
    steady_from_s: float | None = None
    success_steady_rms_m: float = 0.05
    path: Path | None = None
    # what the laws' commands fly as (quadlink.offline.twin): torque (the paper's setting),
    # rates or attitude (through the bundled vehicle's inner loops, configs/sim.toml's)
    setpoint: str = "torque"

    @property
    def columns(self) -> tuple[str, ...]:
        return tuple(c for c, _ in self.vary)

    def scenario(self):
        """The base scenario, with this sweep's duration and steady window."""
        scn = load_scenario(self.base_scenario)
        tm = scn.timing
        tm = dataclasses.replace(tm, duration_s=self.duration_s or tm.duration_s,
                                 steady_from_s=self.steady_from_s or tm.steady_from_s)
        return dataclasses.replace(scn, timing=tm)

    def definition(self) -> dict:
        """Everything that decides a flight's row: the spec (less the flight count, so that a
        sweep can be extended) and the configs it flies with."""
        from .engine import ENGINE
        scn_path = load_scenario(self.base_scenario).path
        return {"engine": ENGINE, "base_scenario": self.base_scenario, "controllers": list(self.controllers),
                "seed": self.seed, "duration_s": self.duration_s,
                "steady_from_s": self.steady_from_s,
                "vary": [[c, d.to_json()] for c, d in self.vary],
                "scenario_toml": scn_path.read_text(), "vehicle_toml": VEHICLE_FILE.read_text(),
                "gains_toml": GAINS_FILE.read_text(), **self._setpoint_definition()}

    def _setpoint_definition(self) -> dict:
        """A twin sweep's setpoint and the bundled vehicle it flies through (nothing for torque:
        the hashes of the sweeps made before the setpoint existed stay what they were)."""
        if self.setpoint == "torque":
            return {}
        from sim_bridge.vehicle_config import SIM_FILE
        return {"setpoint": self.setpoint, "sim_toml": SIM_FILE.read_text()}

    def to_json(self) -> dict:
        return {"name": self.name, "description": self.description,
                "base_scenario": self.base_scenario, "controllers": list(self.controllers),
                "flights": self.flights, "seed": self.seed,
                "vary": [[c, dataclasses.asdict(d)] for c, d in self.vary],
                "duration_s": self.duration_s, "steady_from_s": self.steady_from_s,
                "success_steady_rms_m": self.success_steady_rms_m,
                **({"setpoint": self.setpoint} if self.setpoint != "torque" else {})}

    @classmethod
    def from_json(cls, d: dict) -> "SweepSpec":
        vary = tuple((c, Dist(**{**dd, "values": tuple(dd.get("values", ()))})) for c, dd in d["vary"])
        return cls(**{**d, "controllers": tuple(d["controllers"]), "vary": vary})

    def digest(self) -> str:
        blob = json.dumps(self.definition(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()


def sweep_names() -> list[str]:
    return sorted(p.stem for p in SWEEP_DIR.glob("*.toml"))


def resolve_spec_path(name_or_path: str | Path) -> Path:
    return named_or_path(name_or_path, SWEEP_DIR, "sweep")


def _number(v, path, key, *, integer=False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (integer and not isinstance(v, int)):
        raise ConfigError(f"{where(path, key)}: expected {'an integer' if integer else 'a number'}, got {v!r}")
    if not math.isfinite(v):
        raise ConfigError(f"{where(path, key)}: must be finite, got {v!r}")
    return v if integer else float(v)


def parse_dist(value, path, key: str, lo: float, hi: float | None) -> Dist:
    """A distribution table (or a plain number) whose support must lie inside [lo, hi]."""
    span = f"[{lo:g}, {hi:g}]" if hi is not None else f">= {lo:g}"

    def inside(x, what):
        if x < lo or (hi is not None and x > hi):
            raise ConfigError(f"{where(path, key)}: {what} {x:g} is outside the valid range {span}")
        return x

    if not isinstance(value, dict):
        return Dist("fixed", low=inside(_number(value, path, key), "value"))
    kind = value.get("dist")
    if kind not in DISTRIBUTIONS:
        raise ConfigError(f"{where(path, key)}: unknown distribution {kind!r}{suggest(str(kind), DISTRIBUTIONS)} "
                          f"(write e.g. {{ dist = \"uniform\", low = 0.8, high = 1.2 }})")
    need = DISTRIBUTIONS[kind]
    for k in value:
        if k != "dist" and k not in need:
            raise ConfigError(f"{where(path, key)}: unknown key {k!r} for dist = {kind!r}{suggest(k, need)}")
    missing = [k for k in need if k not in value]
    if missing:
        raise ConfigError(f"{where(path, key)}: dist = {kind!r} needs {', '.join(need)}; missing {', '.join(missing)}")
    if kind == "choice":
        vals = value["values"]
        if not isinstance(vals, list) or not vals:
            raise ConfigError(f"{where(path, key)}: 'values' must be a non-empty list of numbers")
        return Dist("choice", values=tuple(inside(_number(v, path, key), "choice") for v in vals))
    nums = {k: _number(value[k], path, key) for k in need}
    low, high = inside(nums["low"], "low"), inside(nums["high"], "high")
    if not low <= high:
        raise ConfigError(f"{where(path, key)}: low {low:g} must not exceed high {high:g}")
    if kind == "loguniform" and low <= 0.0:
        raise ConfigError(f"{where(path, key)}: a log-uniform distribution needs low > 0, got {low:g}")
    if kind == "truncnormal":
        if not nums["std"] > 0.0:
            raise ConfigError(f"{where(path, key)}: std must be > 0, got {nums['std']:g}")
        return Dist("truncnormal", low=low, high=high, mean=nums["mean"], std=nums["std"])
    return Dist(kind, low=low, high=high)


def _gains(table, path, vary: list, ctrls) -> None:
    if not isinstance(table, dict):
        raise ConfigError(f"{where(path, 'vary.gains')}: must be a table of controller tables")
    for name, fields in table.items():
        key = f"vary.gains.{name}"
        if name not in controllers.REGISTRY:
            raise ConfigError(f"{where(path, key)}: unknown controller{suggest(name, controllers.REGISTRY)}")
        if name not in ctrls:
            raise ConfigError(f"{where(path, key)}: {name} is not among sweep.controllers "
                              f"({', '.join(ctrls)}); add it there or remove this table")
        if not isinstance(fields, dict):
            raise ConfigError(f"{where(path, key)}: must be a table of gain scales")
        gains_cls = controllers.REGISTRY[name][1]
        numeric = {f.name for f in dataclasses.fields(gains_cls)
                   if isinstance(f.default, (float, tuple)) and not isinstance(f.default, bool)}
        for field, value in fields.items():
            if field not in numeric:
                raise ConfigError(f"{where(path, f'{key}.{field}')}: not a numeric gain of {name}"
                                  f"{suggest(field, numeric)}")
            vary.append((f"gains.{name}.{field}", parse_dist(value, path, f"{key}.{field}", *GAIN_RANGE)))


def _check_rates(dist: Dist, physics_hz: float, path) -> None:
    """The controller runs every n-th physics step (quadlink.base.timing): a rate that does not
    divide the physics rate would fly at another rate than its row says."""
    if dist.kind not in ("fixed", "choice"):
        raise ConfigError(f"{where(path, 'vary.control_rate_hz')}: the control rate runs every n-th "
                          f"physics step; give dist = \"choice\" of rates that divide "
                          f"{physics_hz:g} Hz (e.g. [100, 250, 500, 1000])")
    for r in dist.values or (dist.low,):
        check_control_rate(r, physics_hz, where=lambda key: where(path, f"vary.{key}"))


def load_spec(name_or_path: str | Path, *, flights: int | None = None) -> SweepSpec:
    path = resolve_spec_path(name_or_path)
    data = load_toml(path)
    for k in data:
        if k not in TOP_KEYS:
            raise ConfigError(f"{where(path, k)}: unknown table{suggest(k, TOP_KEYS)}")
    meta = data.get("sweep")
    if not isinstance(meta, dict):
        raise ConfigError(f"{path}: a sweep needs a [sweep] table with base_scenario, controllers, flights and seed")
    for k in meta:
        if k not in SWEEP_KEYS:
            raise ConfigError(f"{where(path, 'sweep.' + k)}: unknown key{suggest(k, SWEEP_KEYS)}")
    for k in ("base_scenario", "controllers", "flights", "seed"):
        if k not in meta:
            raise ConfigError(f"{path}: [sweep] needs {k!r}")
    for k in ("name", "description", "base_scenario"):
        if k in meta and not isinstance(meta[k], str):
            raise ConfigError(f"{where(path, 'sweep.' + k)}: expected a string, got {meta[k]!r}")
    base = meta["base_scenario"]
    if base.endswith(".toml") and not Path(base).is_absolute():
        base = str((path.parent / base).resolve())  # beside the spec: a study folder moves whole
    try:
        scn = load_scenario(base)
    except ConfigError as e:
        raise ConfigError(f"{where(path, 'sweep.base_scenario')}: {e}") from None
    ctrls = meta["controllers"]
    if not isinstance(ctrls, list) or not ctrls or not all(isinstance(c, str) for c in ctrls):
        raise ConfigError(f"{where(path, 'sweep.controllers')}: expected a non-empty list of names")
    for c in ctrls:
        if c not in controllers.REGISTRY:
            raise ConfigError(f"{where(path, 'sweep.controllers')}: unknown controller {c!r}"
                              f"{suggest(c, controllers.REGISTRY)}")
    if len(set(ctrls)) != len(ctrls):
        raise ConfigError(f"{where(path, 'sweep.controllers')}: a controller is listed twice")
    n = flights if flights is not None else _number(meta["flights"], path, "sweep.flights", integer=True)
    if not 1 <= n <= MAX_FLIGHTS:
        at = "--flights" if flights is not None else where(path, "sweep.flights")
        raise ConfigError(f"{at}: the number of flights must be in [1, {MAX_FLIGHTS}], got {n}")
    seed = _number(meta["seed"], path, "sweep.seed", integer=True)
    if seed < 0:
        raise ConfigError(f"{where(path, 'sweep.seed')}: must be >= 0, got {seed}")
    tm = scn.timing
    duration = meta.get("duration_s")
    if duration is not None:
        duration = _number(duration, path, "sweep.duration_s")
    steady = meta.get("steady_from_s")
    if steady is not None:
        steady = _number(steady, path, "sweep.steady_from_s")
    given = {"duration_s": duration, "steady_from_s": steady}

    def at(key):  # a value the spec leaves out is the base scenario's, and the spec can set it
        return where(path, f"sweep.{key}") + ("" if given.get(key) is not None else
                                             f" (not set: the base scenario's {key})")

    check_timing(tm.duration_s if duration is None else duration,
                 tm.steady_from_s if steady is None else steady, where=at)
    success = _number(meta.get("success_steady_rms_m", 0.05), path, "sweep.success_steady_rms_m")
    if not success > 0:
        raise ConfigError(f"{where(path, 'sweep.success_steady_rms_m')}: must be > 0, got {success:g}")
    setpoint = meta.get("setpoint", "torque")
    from quadlink.offline.twin import check_setpoint
    check_setpoint(setpoint if isinstance(setpoint, str) else repr(setpoint), where(path, "sweep.setpoint"))
    vary: list = []
    table = data.get("vary", {})
    if not isinstance(table, dict):
        raise ConfigError(f"{where(path, 'vary')}: must be a table of quantities")
    for k, v in table.items():
        if k == "gains":
            _gains(v, path, vary, ctrls)
            continue
        if k not in QUANTITIES:
            raise ConfigError(f"{where(path, 'vary.' + k)}: unknown quantity{suggest(k, list(QUANTITIES) + ['gains'])}")
        lo, hi, _ = QUANTITIES[k]
        if k == "control_rate_hz":
            hi = tm.physics_rate_hz
        dist = parse_dist(v, path, "vary." + k, lo, hi)
        if k == "control_rate_hz":
            _check_rates(dist, tm.physics_rate_hz, path)
        vary.append((k, dist))
    return SweepSpec(name=meta.get("name", path.stem), description=meta.get("description", ""),
                     base_scenario=base, controllers=tuple(ctrls), flights=n, seed=seed,
                     vary=tuple(vary), duration_s=duration, steady_from_s=steady,
                     success_steady_rms_m=success, path=path, setpoint=setpoint)
