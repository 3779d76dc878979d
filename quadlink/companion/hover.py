"""The vehicle's hover thrust, learned in flight. Sans-I/O: samples and `now` in.

The laws command a collective force F [N] for the paper's vehicle; the companion sends
T = F / F_max with F_max = m g / hover_thrust, so that a law's "m g" is the autopilot's hover
thrust whatever the real vehicle weighs. The autopilot's hover parameter (PX4 MPC_THR_HOVER,
ArduCopter MOT_THST_HOVER) can be wrong: ArduCopter SITL reports 0.39 and hovers at 0.365,
and a law without integral action then flies a steady height offset (docs/autopilots.md).

The learner measures it, as PX4's own hover-thrust estimator does: the vertical part of the
collective that was sent, T cos(phi) cos(theta), against the vertical acceleration it gave,

    hover = g * LP2(T cos phi cos theta) / (g + LP2(a_z))

both through the same two first-order low-passes in a row (time constant `tau_s` each).
LP2(a_z) is taken as (LP(v_z) - LP2(v_z)) / tau_s (the low-pass of a derivative is the
derivative of the low-pass), so no velocity is differentiated and the estimator's velocity
noise is filtered, not amplified. The
estimate is believed after `warmup_s`, and kept within `max_change` (a fraction) of the
autopilot's value: a learner that disagrees more than that is told so, not followed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

# Samples tilted more than ~25 deg are skipped: an attitude that swings that far says more
# about the attitude loop than about the thrust (PX4 SIH at the paper's gains).
COS_TILT_MIN = 0.9


@dataclass(frozen=True)
class HoverLearnConfig:
    enabled: bool = False
    tau_s: float = 2.0          # low-pass time constant [s]
    warmup_s: float = 2.0       # samples before the estimate is used [s]
    max_change: float = 0.3     # largest departure from the autopilot's value (fraction)

    def __post_init__(self):
        for name in ("tau_s", "warmup_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0.0):
                raise ValueError(f"hover learning: {name} must be a positive number of seconds, not {v!r}")
        if not (0.0 < self.max_change < 1.0):
            raise ValueError(f"hover learning: max_change must be a fraction in (0, 1), not {self.max_change!r}")


class HoverLearner:
    """Feed one sample a control tick (`update`); `hover` is the thrust to believe."""

    def __init__(self, hover0: float, g_m_s2: float, cfg: HoverLearnConfig):
        if not (0.0 < hover0 < 1.0):
            raise ValueError(f"hover thrust must be in (0, 1), not {hover0!r}")
        self.hover0 = hover0
        self.hover = hover0
        self.g = g_m_s2
        self.cfg = cfg
        self._t0 = None
        self._t = None
        self._tc = hover0       # LP(T cos tilt), starting at the autopilot's word
        self._tc2 = hover0      # LP2(T cos tilt)
        self._vz = None         # LP(v_z)
        self._vz2 = None        # LP2(v_z)
        self.clamped = False

    def update(self, now: float, thrust_norm: float, cos_tilt: float, vz_up_m_s: float) -> float:
        """One sample: the collective sent (normalised), cos(phi) cos(theta), the vertical
        velocity (up). Non-finite or out-of-range samples are skipped. Returns `hover`."""
        if not (math.isfinite(thrust_norm) and math.isfinite(cos_tilt) and math.isfinite(vz_up_m_s)
                and 0.0 <= thrust_norm <= 1.0 and COS_TILT_MIN <= cos_tilt <= 1.0 and abs(vz_up_m_s) < 20.0):
            return self.hover
        if self._t is None:
            self._t0 = self._t = now
            self._vz = self._vz2 = vz_up_m_s
            return self.hover
        dt = now - self._t
        if not (0.0 < dt < 0.5):  # a gap or a clock step: start the filter's memory again
            self._t = now
            self._vz = self._vz2 = vz_up_m_s
            return self.hover
        self._t = now
        tau = self.cfg.tau_s
        a = dt / (tau + dt)
        self._tc += a * (thrust_norm * cos_tilt - self._tc)
        self._tc2 += a * (self._tc - self._tc2)
        self._vz += a * (vz_up_m_s - self._vz)
        self._vz2 += a * (self._vz - self._vz2)
        if now - self._t0 < self.cfg.warmup_s:
            return self.hover
        az = (self._vz - self._vz2) / tau
        h = self.g * self._tc2 / (self.g + az)
        lo, hi = self.hover0 * (1.0 - self.cfg.max_change), self.hover0 * (1.0 + self.cfg.max_change)
        self.clamped = not (lo <= h <= hi)
        self.hover = min(hi, max(lo, h))
        return self.hover


def learn_hover(learner: HoverLearner, encoder, model, now: float, cmd, state) -> None:
    """One control tick: the collective the autopilot was given (the encoder undoes any angle
    boost, so it is the law's) against the climb it gave; the encoder's thrust scale follows
    what was learned."""
    from quadlink.companion.setpoints import ThrustScale
    t = min(1.0, max(0.0, cmd.thrust_n / encoder.thrust.thrust_max_n))
    phi, theta = state.euler_rad[0], state.euler_rad[1]
    before = learner.hover
    hover = learner.update(now, t, math.cos(phi) * math.cos(theta), state.vel_w_m_s[2])
    if hover != before:
        encoder.thrust = ThrustScale(model.mass_kg * model.g_m_s2 / hover, hover)
