"""Velocity made to agree with the position it is scored on. Sans-I/O: samples in.

The laws damp with the autopilot's velocity estimate and are judged on its position estimate.
When the two disagree slowly (PX4 1.15 SIH: the velocity's mean over 2 s differs from the
position's change by 0.16-0.35 m/s RMS; ArduCopter 4.7 SITL: 0.02 m/s), a law settles where
its velocity says it is at rest while its position drifts (a PD law: an offset of
(a0 + a1) / (1 + a0 a1) times the bias). The blend keeps the estimate's velocity for what is
fast and takes the slow part from the position:

    v = v_est + b,   b = LP_tau(dp/dt - v_est)

with dp/dt from consecutive position samples on the autopilot's clock, so a delayed or
repeated message changes nothing. Off unless asked for (`--velocity-from-position TAU`).
"""
from __future__ import annotations

import math


class VelocityBlend:
    """`update(t_s, pos, vel)` per control tick; returns the velocity to believe."""

    def __init__(self, tau_s: float, max_bias_m_s: float = 2.0):
        if not (math.isfinite(tau_s) and tau_s > 0.0):
            raise ValueError(f"velocity blend: tau must be a positive number of seconds, not {tau_s!r}")
        self.tau_s = tau_s
        self.max_bias_m_s = max_bias_m_s
        self.bias = (0.0, 0.0, 0.0)
        self._t = None
        self._p = None

    def update(self, t_s: float, pos, vel) -> tuple:
        if not all(math.isfinite(v) for v in (t_s, *pos, *vel)):
            return tuple(vel)
        if self._t is None or t_s == self._t:
            if self._t is None:
                self._t, self._p = t_s, tuple(pos)
            return self._apply(vel)
        dt = t_s - self._t
        if not (0.0 < dt < 0.5):  # reordered, or after a gap: restart the differences only
            self._t, self._p = t_s, tuple(pos)
            return self._apply(vel)
        a = dt / (self.tau_s + dt)
        lim = self.max_bias_m_s
        self.bias = tuple(max(-lim, min(lim, b + a * ((p - p0) / dt - v - b)))
                          for b, p, p0, v in zip(self.bias, pos, self._p, vel))
        self._t, self._p = t_s, tuple(pos)
        return self._apply(vel)

    def _apply(self, vel) -> tuple:
        return tuple(v + b for v, b in zip(vel, self.bias))
