"""Named scenarios (configs/scenarios/*.toml), fixed so results compare across versions.

A scenario fixes the reference, the true vehicle (what the controllers are *not* told), the
disturbance, the wind (drag on the airspeed, sim_bridge.dynamics), measurement noise and the
control timing. Controllers are always told the
vehicle of configs/vehicle.toml.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from controllers.params import ModelParams
from sim_bridge import disturbances
from sim_bridge.noise import NoiseSpec
from sim_bridge.params import VehicleParams

from quadlink.base.config import (CONFIG_DIR, ConfigError, build_dataclass, load_toml, named_or_path,
                                  suggest, where)
from quadlink.base.timing import check_timing
from quadlink.base.trajectories import make_trajectory

SCENARIO_DIR = CONFIG_DIR / "scenarios"
VEHICLE_FILE = CONFIG_DIR / "vehicle.toml"


@dataclass(frozen=True)
class Timing:
    duration_s: float = 30.0
    steady_from_s: float = 10.0
    control_rate_hz: float = 1000.0
    control_delay_s: float = 0.0
    physics_rate_hz: float = 1000.0


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    timing: Timing
    trajectory: object
    true_vehicle: VehicleParams
    model: ModelParams  # what controllers are told
    disturbance_table: object
    noise: NoiseSpec
    path: Path | None = None
    wind_table: object = None  # [wind]: w(t) [m/s, NWU], the disturbance kinds on x, y, z

    def disturbance(self):
        return disturbances.from_config(self.disturbance_table, f"{self.path}: [disturbance]")

    def wind(self):
        """The wind model, or None when the scenario has no [wind]."""
        if self.wind_table is None:
            return None
        return disturbances.wind_from_config(self.wind_table, f"{self.path}: [wind]")

    def bias_targets(self) -> dict:
        """What an adaptive bias (absmc-bias's b_hat) should learn here: the constant part of
        the disturbance, plus on the position axes the equivalent of a steady wind, kf w / m of
        the true vehicle [m/s^2] (the drag on the airspeed, -kf (v - w) / m, is -kf v / m plus
        that). Gusts and sines are not constant and are left out."""
        d = disturbances.constant_part(self.disturbance())
        w = self.wind()
        wc = disturbances.constant_part(w) if w is not None else (0.0,) * 6
        v = self.true_vehicle
        kf = (v.kfx_n_s_m, v.kfy_n_s_m, v.kfz_n_s_m)
        return {"position": [d[i] + kf[i] * wc[i] / v.mass_kg for i in range(3)],
                "attitude": list(d[3:])}



def scenario_names() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def vehicle_file(path: str | Path) -> Path:
    """A vehicle description: a TOML file in configs/vehicle.toml's format (`fly --vehicle`).
    No vehicles ship by name: a vehicle `quadlink identify` flew is its profile's."""
    p = Path(path)
    if p.suffix != ".toml" and not p.exists():
        raise ConfigError(f"--vehicle {str(path)!r}: not a file; give a TOML in the format of "
                          f"configs/vehicle.toml, or fly a vehicle `quadlink identify` learnt with "
                          f"--profile NAME|FILE (shipped: {', '.join(profile_names())})")
    return p


def profile_names() -> list[str]:
    return sorted(p.stem for p in (CONFIG_DIR / "profiles").glob("*.toml"))


def load_vehicle(path: Path | str | None = None, *, base: VehicleParams | None = None) -> VehicleParams:
    """configs/vehicle.toml, or another file in its format; with `base`, the keys the file
    leaves out keep base's values (a partial description: e.g. only the drag)."""
    path = Path(path) if path else VEHICLE_FILE
    data = load_toml(path)
    unknown = set(data) - {"vehicle"}
    if unknown:
        k = sorted(unknown)[0]
        raise ConfigError(f"{where(path, k)}: unknown table{suggest(k, ['vehicle'])}")
    return build_dataclass(VehicleParams, data.get("vehicle", {}), path, "vehicle", base=base)


def model_from_vehicle(v: VehicleParams) -> ModelParams:
    """The controllers' belief: the same physical numbers as the nominal vehicle."""
    names = {f.name for f in dataclasses.fields(ModelParams)}
    return ModelParams(**{k: getattr(v, k) for k in names if hasattr(v, k)})


TOP_KEYS = {"scenario", "trajectory", "true_vehicle", "disturbance", "wind", "noise", "timing"}
SCENARIO_KEYS = {"name", "description"}


def load_scenario(name_or_path: str | Path, vehicle_path: Path | str | None = None) -> Scenario:
    path = named_or_path(name_or_path, SCENARIO_DIR, "scenario")
    data = load_toml(path)
    for k in data:
        if k not in TOP_KEYS:
            raise ConfigError(f"{where(path, k)}: unknown table{suggest(k, TOP_KEYS)}")
    meta = data.get("scenario", {})
    for k in meta:
        if k not in SCENARIO_KEYS:
            raise ConfigError(f"{where(path, 'scenario.' + k)}: unknown key{suggest(k, SCENARIO_KEYS)}")
        if not isinstance(meta[k], str):
            raise ConfigError(f"{where(path, 'scenario.' + k)}: expected a string, got {meta[k]!r}")
    nominal = load_vehicle(vehicle_path)
    timing = build_dataclass(Timing, data.get("timing", {}), path, "timing")
    check_timing(timing.duration_s, timing.steady_from_s, timing.control_rate_hz,
                 timing.physics_rate_hz, where=lambda key: where(path, f"timing.{key}"))
    if timing.control_delay_s < 0:
        raise ConfigError(f"{where(path, 'timing.control_delay_s')}: must be >= 0")
    dt = 1.0 / timing.physics_rate_hz
    if 0.0 < timing.control_delay_s < dt:  # (the engines count delays in whole physics steps)
        raise ConfigError(f"{where(path, 'timing.control_delay_s')}: {timing.control_delay_s:g} s is "
                          f"shorter than the physics step ({dt:g} s) and would be flown as "
                          f"{round(timing.control_delay_s / dt) * dt:g} s; set 0 (none) or at least {dt:g} s")
    truth = build_dataclass(VehicleParams, data.get("true_vehicle", {}), path, "true_vehicle",
                            base=nominal)
    traj = make_trajectory(data.get("trajectory", {"kind": "helix"}), path)
    noise = build_dataclass(NoiseSpec, data.get("noise", {}), path, "noise")
    dist_table = data.get("disturbance")
    try:
        disturbances.from_config(dist_table, where(path, "disturbance"))
    except ValueError as e:
        raise ConfigError(str(e)) from None
    wind_table = data.get("wind")
    if wind_table is not None:
        try:
            disturbances.wind_from_config(wind_table, where(path, "wind"))
        except ValueError as e:
            raise ConfigError(str(e)) from None
    return Scenario(name=meta.get("name", path.stem), description=meta.get("description", ""),
                    timing=timing, trajectory=traj, true_vehicle=truth,
                    model=model_from_vehicle(nominal), disturbance_table=dist_table,
                    noise=noise, path=path, wind_table=wind_table)
