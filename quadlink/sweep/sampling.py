"""Flight i of a sweep: its sampled values, and the scenario, start and gains they make.

Flight i's randomness depends only on (seed, i): each quantity draws from its own stream
`SeedSequence([seed, i, crc32(name)])`, so a flight is the same whichever worker flies it,
in whatever order, and adding a quantity to a spec leaves the other quantities' draws as they
were. The measurement noise and a random disturbance are seeded from the flight's own seed
`SeedSequence([seed, i])`. Every controller of a sweep flies the same sampled vehicle
(a paired comparison).

Scales multiply what the controllers are told (mass, inertia, drag: configs/vehicle.toml,
through the base scenario's model) or the base scenario's own value (disturbance, trajectory).
"""
from __future__ import annotations

import dataclasses
import zlib
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr, ndtri

import controllers

from quadlink.base.config import ConfigError, where
from quadlink.base.gains import load_gains

from .spec import Dist, SweepSpec


def flight_seed(seed: int, flight_id: int) -> int:
    """The flight's own 32-bit seed (noise, random disturbance), from (seed, flight_id) only."""
    return int(np.random.SeedSequence([seed, flight_id]).generate_state(1)[0])


def draw(dist: Dist, rng: np.random.Generator) -> float:
    if dist.kind == "fixed":
        return float(dist.low)
    if dist.kind == "uniform":
        return float(rng.uniform(dist.low, dist.high))
    if dist.kind == "loguniform":
        return float(np.exp(rng.uniform(np.log(dist.low), np.log(dist.high))))
    if dist.kind == "choice":
        return float(dist.values[int(rng.integers(len(dist.values)))])
    if dist.kind == "truncnormal":
        # inverse CDF over the kept interval: exact, one uniform draw, no rejection loop
        a, b = ((dist.low - dist.mean) / dist.std, (dist.high - dist.mean) / dist.std)
        u = rng.uniform(ndtr(a), ndtr(b))
        return float(min(max(dist.mean + dist.std * ndtri(u), dist.low), dist.high))
    raise ValueError(f"unknown distribution {dist.kind!r}")


def sample_values(spec: SweepSpec, flight_id: int) -> dict[str, float]:
    out = {}
    for column, dist in spec.vary:
        ss = np.random.SeedSequence([spec.seed, flight_id, zlib.crc32(column.encode())])
        out[column] = draw(dist, np.random.default_rng(ss))
    return out


@dataclass(frozen=True)
class Flight:
    flight_id: int
    flight_seed: int
    values: dict
    scenario: object  # quadlink.offline.scenarios.Scenario, with the sampled truth
    x0: tuple | None  # the 12-state at the start (None: at rest at the origin)
    gains: dict  # controller -> its Gains with the sampled scales (only those varied)


def _scale_vec(v, s: float):
    if isinstance(v, dict):
        return {k: x * s for k, x in v.items()}
    if isinstance(v, list):
        return [x * s for x in v]
    return v  # left to the disturbance model's own validation


def scale_disturbance(table, amp: float, offset: float, freq: float, seed: int):
    """The base disturbance table with its amplitudes, offsets and frequencies scaled, and a
    random disturbance reseeded per flight."""
    if table is None:
        return None
    if isinstance(table, list):
        return [scale_disturbance(t, amp, offset, freq, seed + i) for i, t in enumerate(table)]
    t = dict(table)
    kind = t.get("kind", "none")
    if kind == "constant":
        t["value"] = _scale_vec(t.get("value", {}), offset)
    elif kind == "step_gust":
        t["value"] = _scale_vec(t.get("value", {}), amp)
    elif kind == "random":
        t["rms"] = _scale_vec(t.get("rms", {}), amp)
        t["bandwidth_hz"] = t.get("bandwidth_hz", 1.0) * freq
        t["seed"] = seed
    elif kind == "sines":
        t["offset"] = _scale_vec(t.get("offset", {}), offset)
        t["terms"] = {axis: [[term[0] * amp, term[1] * freq, *term[2:]] for term in terms]
                      for axis, terms in t.get("terms", {}).items()}
    return t


TRAJECTORY_RADIUS_FIELDS = ("radius_m", "size_m")
TRAJECTORY_RATE_FIELDS = ("omega_rad_s",)


def scale_trajectory(traj, radius: float, speed: float):
    changes = {}
    names = {f.name for f in dataclasses.fields(traj)}
    for f in TRAJECTORY_RADIUS_FIELDS:
        if f in names and radius != 1.0:
            changes[f] = getattr(traj, f) * radius
    if speed != 1.0:
        for f in TRAJECTORY_RATE_FIELDS:
            if f in names:
                changes[f] = getattr(traj, f) * speed
        if "segment_s" in names:  # minimum-jerk waypoints: faster moves, shorter dwells
            changes["segment_s"] = traj.segment_s / speed
            changes["dwell_s"] = traj.dwell_s / speed
    return dataclasses.replace(traj, **changes) if changes else traj


def check_spec(spec: SweepSpec, scn) -> None:
    """What the spec file alone cannot show: a trajectory quantity needs a base trajectory
    that has a radius (or size) and a speed."""
    names = {f.name for f in dataclasses.fields(scn.trajectory)}
    for column in spec.columns:
        if column == "trajectory_radius_scale" and not names & set(TRAJECTORY_RADIUS_FIELDS):
            raise ConfigError(f"{where(spec.path, 'vary.' + column)}: the base trajectory "
                              f"({type(scn.trajectory).__name__}) has no radius or size to scale")
        if column == "trajectory_speed_scale" and not names & {*TRAJECTORY_RATE_FIELDS, "segment_s"}:
            raise ConfigError(f"{where(spec.path, 'vary.' + column)}: the base trajectory "
                              f"({type(scn.trajectory).__name__}) has no speed to scale")


def _scaled_gains(gains, scales: dict):
    changes = {}
    for field, s in scales.items():
        v = getattr(gains, field)
        changes[field] = tuple(x * s for x in v) if isinstance(v, tuple) else v * s
    return dataclasses.replace(gains, **changes)


def make_flight(spec: SweepSpec, base, flight_id: int) -> Flight:
    """Flight `flight_id` of `spec`, on `base` (spec.scenario(), passed in to load it once)."""
    v = sample_values(spec, flight_id)
    seed = flight_seed(spec.seed, flight_id)
    model, truth = base.model, base.true_vehicle
    t = {}
    if "mass_scale" in v:
        t["mass_kg"] = model.mass_kg * v["mass_scale"]
    if "inertia_scale" in v:
        s = v["inertia_scale"]
        t.update(ixx_kg_m2=model.ixx_kg_m2 * s, iyy_kg_m2=model.iyy_kg_m2 * s, izz_kg_m2=model.izz_kg_m2 * s)
    if "drag_pos_scale" in v:
        s = v["drag_pos_scale"]
        t.update(kfx_n_s_m=model.kfx_n_s_m * s, kfy_n_s_m=model.kfy_n_s_m * s, kfz_n_s_m=model.kfz_n_s_m * s)
    if "drag_att_scale" in v:
        s = v["drag_att_scale"]
        t.update(kax_nm_s2=model.kax_nm_s2 * s, kay_nm_s2=model.kay_nm_s2 * s, kaz_nm_s2=model.kaz_nm_s2 * s)
    noise = dataclasses.replace(base.noise, seed=seed, **{
        f: v[f"noise_{f}"] for f in ("pos_m", "vel_m_s", "angle_rad", "rate_rad_s") if f"noise_{f}" in v})
    timing = dataclasses.replace(base.timing, **{k: v[k] for k in ("control_delay_s", "control_rate_hz") if k in v})
    dist = scale_disturbance(base.disturbance_table, v.get("disturbance_amp_scale", 1.0),
                             v.get("disturbance_offset_scale", 1.0),
                             v.get("disturbance_freq_scale", 1.0), seed)
    traj = scale_trajectory(base.trajectory, v.get("trajectory_radius_scale", 1.0),
                            v.get("trajectory_speed_scale", 1.0))
    scn = dataclasses.replace(base, true_vehicle=dataclasses.replace(truth, **t), noise=noise,
                              timing=timing, disturbance_table=dist, trajectory=traj,
                              name=f"{spec.name}#{flight_id}")
    x0 = None
    if "initial_dx_m" in v or "initial_dy_m" in v:
        x0 = (v.get("initial_dx_m", 0.0), v.get("initial_dy_m", 0.0)) + (0.0,) * 10
    scales: dict[str, dict] = {}
    for column, value in v.items():
        if column.startswith("gains."):
            _, ctrl, field = column.split(".", 2)
            scales.setdefault(ctrl, {})[field] = value
    gains = {c: _scaled_gains(load_gains(c), s) for c, s in scales.items()}
    return Flight(flight_id, seed, v, scn, x0, gains)


def controller_for(flight: Flight, name: str, *, entry: bool = True):
    """The controller with this flight's sampled gains, or None for the configured ones
    (`entry`: see quadlink.base.gains.build_controller)."""
    if name not in flight.gains:
        return None
    cls, _ = controllers.REGISTRY[name]
    return cls(flight.scenario.model, flight.gains[name], entry=entry)
