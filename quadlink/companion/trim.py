"""Integral trim: the reference the law is given, shifted until the vehicle sits on the real one.

A steady push the law has no term for (wind on a real airframe, a thrust-mapping error, a
velocity estimate that disagrees with the position) leaves a law without integral action at
a constant offset from the reference: bsc carried +31.6 mm downwind on ArduCopter SITL in
4 m/s wind, absmc-ext +13 mm (its rho * v cannot represent a push that does not scale with
the velocity; docs/autopilots.md). The trim closes an integral loop *around* the law:

    delta_dot = -ki * (p - p_ref),   the law tracks p_ref + delta

so the law itself is unchanged and sees only a different reference (`--track-integral KI`,
off by default). At steady state p = p_ref whatever the push. It stays well damped while ki
is well below the law's position loop c0 (2 1/s for the bundled gains; flown: 0.5 at c0 2 on
ArduCopter SITL, 1 at c0 3 on PX4 SIH).

Anti-windup: the trim is held (not integrated) while the law reports saturation, while the
error is larger than `window_m` (a take-off transient is the law's to remove), and each axis
is clamped to `limit_m`. Time steps come from the autopilot's position clock, so a repeated
or reordered sample changes nothing. Sans-I/O: samples in, a reference out.
"""
from __future__ import annotations

import math
from dataclasses import replace

from controllers.types import Reference


class TrackIntegral:
    """`update(t_s, pos, ref, saturated)` per control tick; `apply(ref)` gives the law's reference."""

    def __init__(self, ki_per_s: float, limit_m: float = 0.5, window_m: float = 0.5):
        for name, v in (("ki", ki_per_s), ("limit", limit_m), ("window", window_m)):
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"track integral: {name} must be a positive finite number, not {v!r}")
        self.ki = ki_per_s
        self.limit_m = limit_m
        self.window_m = window_m
        self.delta = (0.0, 0.0, 0.0)
        self.held_ticks = 0
        self._t = None

    def update(self, t_s: float, pos, ref: Reference, saturated: bool) -> None:
        if not all(math.isfinite(v) for v in (t_s, *pos)):
            return
        t0, self._t = self._t, t_s if self._t is None else max(self._t, t_s)
        if t0 is None or not (0.0 < t_s - t0 < 0.5):  # first, repeated, reordered, or after a gap
            return
        e = tuple(p - r for p, r in zip(pos, ref.pos_w_m))
        if saturated or math.sqrt(sum(v * v for v in e)) > self.window_m:
            self.held_ticks += 1
            return
        k, lim = self.ki * (t_s - t0), self.limit_m
        self.delta = tuple(max(-lim, min(lim, d - k * ev)) for d, ev in zip(self.delta, e))

    def apply(self, ref: Reference) -> Reference:
        p, d = ref.pos_w_m, self.delta
        return replace(ref, pos_w_m=(p[0] + d[0], p[1] + d[1], p[2] + d[2]))
