"""Disturbance models d(t) = (dx, dy, dz [m/s^2], dphi, dtheta, dpsi [rad/s^2]).

Each model is a callable of time, deterministic (the random one is seeded), so a scenario
replays exactly. Built from a TOML table by `from_config`.
"""
from __future__ import annotations

import math
import random
from dataclasses import dataclass

AXES = ("x", "y", "z", "phi", "theta", "psi")
ZERO6 = (0.0,) * 6


class NoDisturbance:
    def __call__(self, t: float):
        return ZERO6


@dataclass(frozen=True)
class Constant:
    value: tuple

    def __call__(self, t: float):
        return self.value


@dataclass(frozen=True)
class SineSum:
    """Per axis: offset + sum of amp * sin(omega t + phase)."""

    offset: tuple
    terms: tuple  # per axis: tuple of (amp, omega_rad_s, phase_rad)

    def __call__(self, t: float):
        out = []
        for off, terms in zip(self.offset, self.terms):
            v = off
            for amp, w, ph in terms:
                v += amp * math.sin(w * t + ph)
            out.append(v)
        return tuple(out)


@dataclass(frozen=True)
class StepGust:
    """value between t_start and t_end (a rectangular gust), zero elsewhere."""

    value: tuple
    t_start_s: float
    t_end_s: float = math.inf

    def __call__(self, t: float):
        return self.value if self.t_start_s <= t < self.t_end_s else ZERO6


class BandLimitedRandom:
    """Seeded band-limited noise: a sum of n sines with random phases, frequencies spread
    uniformly up to the bandwidth, scaled so each axis has the requested RMS."""

    def __init__(self, rms: tuple, bandwidth_hz: float, seed: int, n_terms: int = 24):
        if bandwidth_hz <= 0.0:
            raise ValueError("band-limited disturbance needs bandwidth_hz > 0")
        rng = random.Random(seed)
        self.rms = tuple(rms)
        amp_scale = math.sqrt(2.0 / n_terms)
        self._terms = tuple(
            tuple((amp_scale * r, 2.0 * math.pi * bandwidth_hz * rng.random(),
                   2.0 * math.pi * rng.random()) for _ in range(n_terms))
            for r in self.rms)

    def __call__(self, t: float):
        return tuple(sum(a * math.sin(w * t + ph) for a, w, ph in terms) for terms in self._terms)


class Sum:
    def __init__(self, parts):
        self.parts = tuple(parts)

    def __call__(self, t: float):
        acc = [0.0] * 6
        for part in self.parts:
            for i, v in enumerate(part(t)):
                acc[i] += v
        return tuple(acc)


KINDS = ("none", "constant", "sines", "step_gust", "random")


def _num(v, key: str, where: str, *, allow_inf: bool = False) -> float:
    """A finite number (TOML int or float), or a ValueError naming the key."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v) or (
            math.isinf(v) and not allow_inf):
        raise ValueError(f"{where}: {key!r} must be a finite number, got {v!r}")
    return float(v)


def _vec6(table: dict, key: str, where: str) -> tuple:
    v = table.get(key, {})
    if isinstance(v, dict):
        unknown = set(v) - set(AXES)
        if unknown:
            raise ValueError(f"{where}: unknown axis {sorted(unknown)} in {key!r}; valid axes: {', '.join(AXES)}")
        return tuple(_num(v.get(a, 0.0), f"{key}.{a}", where) for a in AXES)
    if isinstance(v, (list, tuple)) and len(v) == 6:
        return tuple(_num(x, key, where) for x in v)
    raise ValueError(f"{where}: {key!r} must be a table of axes ({', '.join(AXES)}) or a list of 6 numbers")


def from_config(table: dict | None, where: str = "disturbance"):
    """Build a model from a TOML table: {kind = ..., ...}; a list of tables is summed."""
    if table is None:
        return NoDisturbance()
    if isinstance(table, list):
        return Sum(from_config(t, f"{where}[{i}]") for i, t in enumerate(table))
    if not isinstance(table, dict):
        raise ValueError(f"{where}: must be a table with kind = {' | '.join(KINDS)} (or a list of them)")
    kind = table.get("kind", "none")
    allowed = {"none": {"kind"},
               "constant": {"kind", "value"},
               "sines": {"kind", "offset", "terms"},
               "step_gust": {"kind", "value", "t_start_s", "t_end_s"},
               "random": {"kind", "rms", "bandwidth_hz", "seed"}}
    if kind not in allowed:
        raise ValueError(f"{where}: unknown disturbance kind {kind!r}; valid kinds: {', '.join(KINDS)}")
    unknown = set(table) - allowed[kind]
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {sorted(unknown)} for kind {kind!r}; valid: {sorted(allowed[kind])}")
    if kind == "none":
        return NoDisturbance()
    if kind == "constant":
        return Constant(_vec6(table, "value", where))
    if kind == "step_gust":
        return StepGust(_vec6(table, "value", where), _num(table.get("t_start_s", 0.0), "t_start_s", where),
                        _num(table.get("t_end_s", math.inf), "t_end_s", where, allow_inf=True))
    if kind == "random":
        seed = table.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise ValueError(f"{where}: 'seed' must be an integer, got {seed!r}")
        return BandLimitedRandom(_vec6(table, "rms", where),
                                 _num(table.get("bandwidth_hz", 1.0), "bandwidth_hz", where), seed)
    terms_t = table.get("terms", {})
    unknown = set(terms_t) - set(AXES)
    if unknown:
        raise ValueError(f"{where}: unknown axis {sorted(unknown)} in 'terms'; valid axes: {', '.join(AXES)}")
    terms = []
    for a in AXES:
        lst = terms_t.get(a, [])
        axis_terms = []
        for term in lst:
            if not (isinstance(term, (list, tuple)) and len(term) in (2, 3)):
                raise ValueError(f"{where}: terms.{a} entries must be [amp, omega_rad_s] or [amp, omega_rad_s, phase_rad]")
            amp, w = _num(term[0], f"terms.{a}", where), _num(term[1], f"terms.{a}", where)
            ph = _num(term[2], f"terms.{a}", where) if len(term) == 3 else 0.0
            axis_terms.append((amp, w, ph))
        terms.append(tuple(axis_terms))
    return SineSum(_vec6(table, "offset", where), tuple(terms))


WIND_AXES = ("x", "y", "z")
_VECTOR_KEYS = ("value", "offset", "rms", "terms")


def wind_from_config(table: dict | list | None, where: str = "wind"):
    """A wind model w(t) [m/s, world NWU] from a TOML table: the disturbance kinds above
    (constant, sines, step_gust, random, or a list of them summed) on the axes x, y, z only.
    Vectors are tables of axes or lists of 3 numbers. The model gives 6-tuples whose attitude
    entries are zero (the physics uses the first three)."""
    return from_config(_wind_table(table, where), where)


def _wind_table(table, where: str):
    if isinstance(table, list):
        return [_wind_table(t, f"{where}[{i}]") for i, t in enumerate(table)]
    if not isinstance(table, dict):
        return table  # from_config names the problem
    out = dict(table)
    for key in _VECTOR_KEYS:
        if key not in table:
            continue
        v = table[key]
        if isinstance(v, dict):
            bad = sorted(set(v) - set(WIND_AXES))
            if bad:
                raise ValueError(f"{where}: wind blows along x, y, z (m/s, world north-west-up); "
                                 f"{bad} in {key!r} is not one of them")
        elif key != "terms" and isinstance(v, (list, tuple)) and len(v) == 3:
            out[key] = dict(zip(WIND_AXES, v))
        else:
            raise ValueError(f"{where}: wind {key!r} must be a table of axes (x, y, z) or a list "
                             f"of 3 numbers [m/s], not {v!r}")
    return out


def constant_part(d) -> tuple:
    """The constant part of a model (the offsets of its constant, sine and random parts; gusts
    and sines are not constant), 6 entries: what an adaptive bias can learn."""
    parts = _parts(d)
    if parts is None:
        raise TypeError(f"the constant part of {type(d).__name__} is not known")
    acc = [0.0] * 6
    for kind, value, *_ in parts:
        if kind == 0:
            acc = [a + v for a, v in zip(acc, value)]
    return tuple(acc)


def _parts(d) -> list | None:
    """(kind, value[6], t_start, t_end, terms per axis) for each summed part, or None when d
    is not one of the models above."""
    if d is None or isinstance(d, NoDisturbance):
        return []
    if isinstance(d, Sum):
        # the sum of sums is the sum of their parts, in order: 0 + a + b + c either way
        out = []
        for part in d.parts:
            sub = _parts(part)
            if sub is None:
                return None
            out += sub
        return out
    if type(d) is Constant:
        return [(0, tuple(d.value), 0.0, 0.0, ((),) * 6)]
    if type(d) is SineSum:
        return [(0, tuple(d.offset), 0.0, 0.0, tuple(tuple(t) for t in d.terms))]
    if type(d) is StepGust:
        return [(1, tuple(d.value), d.t_start_s, d.t_end_s, ((),) * 6)]
    if type(d) is BandLimitedRandom:
        return [(0, ZERO6, 0.0, 0.0, d._terms)]
    return None


def compile_disturbance(d):
    """The model d as arrays for the compiled physics (sim_bridge.kernel.disturbance):
    (parts, idx, terms), or None when d is some other callable (then it is called)."""
    import numpy as np
    parts = _parts(d)
    if parts is None:
        return None
    rows = np.zeros((len(parts), 9))
    idx = [0]
    terms = []
    for p, (kind, value, t0, t1, axis_terms) in enumerate(parts):
        if len(value) != 6 or len(axis_terms) != 6:
            return None
        rows[p, 0] = kind
        rows[p, 1:7] = value
        rows[p, 7], rows[p, 8] = t0, t1
        for axis in axis_terms:
            terms += [(float(a), float(w), float(ph)) for a, w, ph in axis]
            idx.append(len(terms))
    return rows, np.array(idx, dtype=np.int64), np.array(terms, dtype=np.float64).reshape(-1, 3)
