"""What the identification mission flies: a held hover with excitation on top, then
constant-velocity legs (quadlink.companion.identify runs it through the `fly` loop).

`IdentPlan` is the reference (a trajectory: `sample(t) -> Reference`) and the schedule of
windows the fits read; `Exciter` is a controller (update/reset/status) that lets a law hold
the reference and adds bounded rate and thrust pulses to its command in each axis's window.
Pulses come in pairs of opposite sign and equal length, so each pair leaves the attitude (or
the climb rate) where it found it and the vehicle never wanders off its hover. `Guard` is the
flight's geofence and estimate-jump check.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from controllers.types import Reference

AXES = ("roll", "pitch", "yaw")


@dataclass(frozen=True)
class Window:
    t0_s: float
    t1_s: float
    what: str  # "roll", "pitch", "yaw", "thrust", "hover", "leg_x", "leg_y", "leg_z"


@dataclass(frozen=True)
class Move:
    """Along `axis` (0, 1, 2: NWU x, y, z) from `start_m` to `end_m` (offsets from the start
    of the mission), at `speed_m_s` with smoothstep ramps of `ramp_s` at both ends."""
    t0_s: float
    axis: int
    start_m: float
    end_m: float
    speed_m_s: float
    ramp_s: float

    @property
    def duration_s(self) -> float:
        return abs(self.end_m - self.start_m) / self.speed_m_s + self.ramp_s

    def offset(self, t: float) -> tuple[float, float, float, float]:
        """(position, velocity, acceleration, jerk) along the axis, relative to the plan's origin."""
        L = self.end_m - self.start_m
        sgn = 1.0 if L >= 0 else -1.0
        V, Tr, T = sgn * self.speed_m_s, self.ramp_s, self.duration_s
        tl = min(max(t - self.t0_s, 0.0), T)

        def ramp(x):  # integral, value, slope, curvature of the smoothstep 3x^2 - 2x^3
            return x ** 3 - 0.5 * x ** 4, 3 * x ** 2 - 2 * x ** 3, 6 * x - 6 * x ** 2, 6 - 12 * x
        if tl < Tr:
            i, s, ds, dds = ramp(tl / Tr)
            return self.start_m + V * Tr * i, V * s, V * ds / Tr, V * dds / Tr ** 2
        if tl > T - Tr:
            i, s, ds, dds = ramp((T - tl) / Tr)
            return self.end_m - V * Tr * i, V * s, -V * ds / Tr, V * dds / Tr ** 2
        return self.start_m + V * Tr * 0.5 + V * (tl - Tr), V, 0.0, 0.0


@dataclass(frozen=True)
class ExciteConfig:
    settle_s: float = 3.0          # hover before and between the parts
    axis_s: float = 5.0            # excitation per axis (roll, pitch, yaw, thrust)
    rate_amp_rad_s: float = 0.6    # roll and pitch pulses: at most 0.6 x 0.25 s = 8.6 deg of tilt
    yaw_amp_rad_s: float = 0.4    # the yaw moment is weak (rotor drag): larger pulses saturate it
    thrust_amp: float = 0.15       # collective pulses as a fraction of the hover's
    pulse_min_s: float = 0.06
    pulse_max_s: float = 0.25
    leg_m: float = 0.8             # the legs run between -leg_m and +leg_m from the start
    leg_speed_m_s: float = 0.8
    leg_z_m: float = 0.4
    leg_z_speed_m_s: float = 0.4
    ramp_s: float = 0.6
    seed: int = 7


class IdentPlan:
    """The mission's reference and its windows, relative to where offboard starts."""

    def __init__(self, cfg: ExciteConfig = ExciteConfig()):
        self.cfg = cfg
        c = cfg
        t = c.settle_s
        self.windows: list[Window] = [Window(0.5, t, "hover")]
        for what in (*AXES, "thrust"):
            self.windows.append(Window(t, t + c.axis_s, what))
            t += c.axis_s
        t += c.settle_s
        self.windows.append(Window(t - c.settle_s + 1.0, t, "hover"))
        self.moves: list[Move] = []
        for axis, D, V in ((0, c.leg_m, c.leg_speed_m_s), (1, c.leg_m, c.leg_speed_m_s),
                           (2, c.leg_z_m, c.leg_z_speed_m_s)):
            for a, b, v, leg in ((0.0, -D, 0.5 * V, False), (-D, D, V, True), (D, -D, V, True), (-D, 0.0, 0.5 * V, False)):
                m = Move(t, axis, a, b, v, c.ramp_s)
                self.moves.append(m)
                if leg:  # the constant-velocity part, less the law's settling after the ramp
                    self.windows.append(Window(t + c.ramp_s + 0.4, t + m.duration_s - c.ramp_s, f"leg_{'xyz'[axis]}"))
                t += m.duration_s + 0.5
        self.duration_s = t + 1.0
        rng = np.random.default_rng(c.seed)
        self.pulses: dict[str, list[tuple[float, float, float]]] = {}
        for w in self.windows:
            if w.what in (*AXES, "thrust"):
                amp = {"yaw": c.yaw_amp_rad_s, "thrust": c.thrust_amp}.get(w.what, c.rate_amp_rad_s)
                seq, s = [], w.t0_s + 0.2
                while True:
                    h = float(rng.uniform(c.pulse_min_s, c.pulse_max_s))
                    if s + 2 * h > w.t1_s - 0.3:
                        break
                    sign = 1.0 if rng.random() < 0.5 else -1.0
                    seq += [(s, s + h, sign * amp), (s + h, s + 2 * h, -sign * amp)]
                    s += 2 * h + float(rng.uniform(0.0, 0.15))
                self.pulses[w.what] = seq

    def sample(self, t: float) -> Reference:
        pos, vel, acc, jerk = [0.0] * 3, [0.0] * 3, [0.0] * 3, [0.0] * 3
        for m in self.moves:
            if t < m.t0_s:
                continue
            if t >= m.t0_s + m.duration_s:
                pos[m.axis] = m.end_m
                continue
            p, v, a, j = m.offset(t)
            pos[m.axis], vel[m.axis], acc[m.axis], jerk[m.axis] = p, v, a, j
        return Reference(tuple(pos), tuple(vel), tuple(acc), tuple(jerk), 0.0, 0.0, 0.0)

    def pulse(self, what: str, t: float) -> float:
        for a, b, v in self.pulses.get(what, ()):
            if a <= t < b:
                return v
        return 0.0

    def mask(self, t_s: np.ndarray, what: str) -> np.ndarray:
        m = np.zeros(len(t_s), dtype=bool)
        for w in self.windows:
            if w.what == what:
                m |= (t_s >= w.t0_s) & (t_s < w.t1_s)
        return m

    def max_offset_m(self) -> float:
        """How far the reference goes from the start."""
        return max(max(abs(m.start_m), abs(m.end_m)) for m in self.moves)


class Exciter:
    """A law holding the plan's reference, with the plan's pulses added to its command."""

    def __init__(self, law, plan: IdentPlan, hover_force_n: float):
        self.law = law
        self.plan = plan
        self.hover_force_n = hover_force_n
        self.t = 0.0

    def reset(self) -> None:
        self.law.reset()
        self.t = 0.0

    @property
    def status(self):
        return self.law.status

    def update(self, state, reference, dt: float):
        cmd = self.law.update(state, reference, dt)
        p = self.plan
        t = self.t
        self.t += dt
        rates = tuple(r + p.pulse(a, t) for r, a in zip(cmd.rate_d_b_rad_s, AXES))
        thrust = cmd.thrust_n + self.hover_force_n * p.pulse("thrust", t)
        return replace(cmd, rate_d_b_rad_s=rates, thrust_n=thrust)


class Guard:
    """Abort to hold (the mission's fault) when the estimate leaves a fence around the first
    tracked position or jumps between two ticks further than the vehicle could move."""

    def __init__(self, fence_m: float, jump_m: float = 0.3, speed_max_m_s: float = 5.0):
        self.fence_m, self.jump_m, self.speed_max_m_s = fence_m, jump_m, speed_max_m_s
        self.start = None
        self.last = None
        self.max_distance_m = 0.0

    def __call__(self, pos, now: float) -> str | None:
        if self.start is None:
            self.start = pos
        if self.last is not None:
            step = math.dist(pos, self.last[0])
            if step > self.jump_m + self.speed_max_m_s * max(0.0, now - self.last[1]):
                self.last = (pos, now)
                return (f"the position estimate jumped {step:.2f} m in one tick: identification "
                        f"aborted to hold and land (its data would be wrong)")
        self.last = (pos, now)
        d = math.dist(pos, self.start)
        self.max_distance_m = max(self.max_distance_m, d)
        if d > self.fence_m:
            return (f"left the {self.fence_m:g} m geofence around the start ({d:.2f} m): "
                    f"identification aborted to hold and land")
        return None
