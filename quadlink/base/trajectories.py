"""Reference trajectories in world NWU: position, velocity, acceleration, jerk and yaw.

Each trajectory is a frozen dataclass with `sample(t) -> Reference`; derivatives are analytic.
`anchored()` moves a trajectory so that it starts where (and facing how) the vehicle is when
offboard control begins.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

from controllers.common import new_reference
from controllers.types import Reference

from quadlink.base.config import ConfigError, _coerce, suggest, where


@dataclass(frozen=True)
class Hover:
    pos_w_m: tuple = (0.0, 0.0, 1.0)
    yaw_rad: float = 0.0

    def sample(self, t: float) -> Reference:
        return Reference(self.pos_w_m, yaw_rad=self.yaw_rad)


@dataclass(frozen=True)
class Helix:
    """x = r cos(w t), y = r sin(w t), z = z0 + climb t (the paper's scenario reference)."""

    radius_m: float = 1.0
    omega_rad_s: float = 0.5
    z0_m: float = 1.0
    climb_m_s: float = 0.1
    yaw_rad: float = 0.0

    def sample(self, t: float) -> Reference:
        r, w = self.radius_m, self.omega_rad_s
        c, s = math.cos(w * t), math.sin(w * t)
        # new_reference: Reference(...) without the frozen __init__ (sampled at 1 kHz)
        return new_reference(
            (r * c, r * s, self.z0_m + self.climb_m_s * t),
            (-r * w * s, r * w * c, self.climb_m_s),
            (-r * w * w * c, -r * w * w * s, 0.0),
            (r * w ** 3 * s, -r * w ** 3 * c, 0.0),
            self.yaw_rad, 0.0, 0.0)


@dataclass(frozen=True)
class Circle:
    radius_m: float = 1.0
    omega_rad_s: float = 0.5
    z_m: float = 1.0
    yaw_rad: float = 0.0

    def sample(self, t: float) -> Reference:
        return Helix(self.radius_m, self.omega_rad_s, self.z_m, 0.0, self.yaw_rad).sample(t)


@dataclass(frozen=True)
class FigureEight:
    """Lemniscate of Gerono: x = a sin(w t), y = a sin(w t) cos(w t) = (a/2) sin(2 w t).

    Optional yaw sweep: psi = yaw + yaw_amp sin(yaw_omega t) (zero amplitude: constant yaw),
    so that the yaw axis, and through the coupling the others, turn too."""

    size_m: float = 1.0
    omega_rad_s: float = 0.4
    z_m: float = 1.0
    yaw_rad: float = 0.0
    yaw_amp_rad: float = 0.0
    yaw_omega_rad_s: float = 0.0

    def sample(self, t: float) -> Reference:
        a, w = self.size_m, self.omega_rad_s
        s1, c1 = math.sin(w * t), math.cos(w * t)
        s2, c2 = math.sin(2 * w * t), math.cos(2 * w * t)
        h = 0.5 * a
        yaw, yaw_rate, yaw_acc = self.yaw_rad, 0.0, 0.0
        if self.yaw_amp_rad != 0.0:
            ya, yw = self.yaw_amp_rad, self.yaw_omega_rad_s
            sy = math.sin(yw * t)
            yaw, yaw_rate, yaw_acc = yaw + ya * sy, ya * yw * math.cos(yw * t), -ya * yw * yw * sy
        return Reference(
            (a * s1, h * s2, self.z_m),
            (a * w * c1, 2 * h * w * c2, 0.0),
            (-a * w * w * s1, -4 * h * w * w * s2, 0.0),
            (-a * w ** 3 * c1, -8 * h * w ** 3 * c2, 0.0),
            yaw, yaw_rate, yaw_acc)


def _smoothstep(s: float):
    """Minimum-jerk blend 0 -> 1 on s in [0, 1]: value and its first three derivatives."""
    if s <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    if s >= 1.0:
        return 1.0, 0.0, 0.0, 0.0
    s2, s3 = s * s, s * s * s
    return (10 * s3 - 15 * s3 * s + 6 * s3 * s2,
            30 * s2 - 60 * s3 + 30 * s2 * s2,
            60 * s - 180 * s2 + 120 * s3,
            60 - 360 * s + 360 * s2)


@dataclass(frozen=True)
class SmoothStep:
    """Minimum-jerk moves between waypoints, `segment_s` each, holding `dwell_s` at each."""

    waypoints_w_m: tuple = ((0.0, 0.0, 1.0), (1.0, 0.0, 1.0), (1.0, 1.0, 1.5), (0.0, 0.0, 1.0))
    segment_s: float = 4.0
    dwell_s: float = 2.0
    yaw_rad: float = 0.0

    def __post_init__(self):
        if len(self.waypoints_w_m) < 1 or any(len(w) != 3 for w in self.waypoints_w_m):
            raise ValueError("waypoints_w_m must be a list of [x, y, z] points")
        if self.segment_s <= 0.0 or self.dwell_s < 0.0:
            raise ValueError("segment_s must be > 0 and dwell_s >= 0")

    def sample(self, t: float) -> Reference:
        wps = self.waypoints_w_m
        period = self.segment_s + self.dwell_s
        k = int(t // period) if t > 0 else 0
        if k >= len(wps) - 1:
            return Reference(tuple(float(v) for v in wps[-1]), yaw_rad=self.yaw_rad)
        a, b = wps[k], wps[k + 1]
        tau = t - k * period - self.dwell_s
        s, ds, dds, ddds = _smoothstep(tau / self.segment_s)
        T = self.segment_s
        d = tuple(bi - ai for ai, bi in zip(a, b))
        return Reference(
            tuple(ai + di * s for ai, di in zip(a, d)),
            tuple(di * ds / T for di in d),
            tuple(di * dds / T ** 2 for di in d),
            tuple(di * ddds / T ** 3 for di in d),
            self.yaw_rad)


@dataclass(frozen=True)
class Anchored:
    """`base` translated and rotated about z so that its t = 0 point sits at `origin_w_m` and
    its heading starts at `yaw0_rad`: where the vehicle is when offboard begins."""

    base: object
    origin_w_m: tuple
    yaw0_rad: float

    def sample(self, t: float) -> Reference:
        r0 = self.base.sample(0.0)
        r = self.base.sample(t)
        dyaw = self.yaw0_rad - r0.yaw_rad
        c, s = math.cos(dyaw), math.sin(dyaw)

        def rot(v):
            return (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])

        rel = tuple(p - p0 for p, p0 in zip(r.pos_w_m, r0.pos_w_m))
        pos = tuple(o + d for o, d in zip(self.origin_w_m, rot(rel)))
        return Reference(pos, rot(r.vel_w_m_s), rot(r.acc_w_m_s2), rot(r.jerk_w_m_s3),
                         r.yaw_rad + dyaw, r.yaw_rate_rad_s, r.yaw_acc_rad_s2)


def anchored(traj, origin_w_m, yaw0_rad: float) -> Anchored:
    return Anchored(traj, tuple(origin_w_m), yaw0_rad)


TRAJECTORIES = {"hover": Hover, "step": SmoothStep, "circle": Circle, "helix": Helix,
                "figure8": FigureEight}


def _value(v, default, path, dotted):
    """A TOML value checked against the field's default: finite numbers, [x, y, z] points."""
    if isinstance(default, tuple) and default and isinstance(default[0], tuple):
        ok = isinstance(v, list) and len(v) >= 1 and all(
            isinstance(p, list) and len(p) == 3 and all(
                isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) for c in p)
            for p in v)
        if not ok:
            raise ConfigError(f"{where(path, dotted)}: expected a list of [x, y, z] points "
                              f"(finite numbers, m), got {v!r}")
        return tuple(tuple(float(c) for c in p) for p in v)
    return _coerce(v, default, path, dotted)


def make_trajectory(table: dict | str, path=None, prefix: str = "trajectory"):
    """From a name or a TOML table {kind = "helix", radius_m = 1.0, ...}."""
    if isinstance(table, str):
        table = {"kind": table}
    kind = table.get("kind")
    if kind not in TRAJECTORIES:
        raise ConfigError(f"{where(path, prefix + '.kind')}: unknown trajectory {kind!r}{suggest(str(kind), TRAJECTORIES)}")
    cls = TRAJECTORIES[kind]
    names = {f.name: f for f in fields(cls)}
    kwargs = {}
    for k, v in table.items():
        if k == "kind":
            continue
        if k not in names:
            raise ConfigError(f"{where(path, prefix + '.' + k)}: unknown key for trajectory {kind!r}{suggest(k, names)}")
        kwargs[k] = _value(v, names[k].default, path, f"{prefix}.{k}")
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{where(path, prefix)}: {e}") from None
