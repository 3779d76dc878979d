"""Plain-Python oracles of the compiled laws' building blocks: dt clamping, the position layer
(paper eqs. 10 and 20), the command filter, the switch, projection, the rotor model (omega_r,
rotor range, yaw gives way first) and W(eta). tests/test_controllers_reference.py builds plain
laws from them and pins every compiled law (controllers.kernel and the laws) to them bit for
bit; tests/test_controllers*.py check their properties. They are test code: no law calls them,
and the package holds one implementation of each formula, the compiled one.

Beyond the paper (said here, as docs/paper.md asks): the yaw moment is cut, PX4-mixer style, to
what the rotors can give beside the commanded thrust and roll/pitch moments (`RotorModel.shape`);
"saturated" (which freezes adaptation and integrators) also covers that cut and rotor range.
Frames as in `controllers.types`: world NWU, body FLU, ZYX Euler angles, Euler-angle rates.
"""
from __future__ import annotations

import math
from math import atan, cos, exp, isfinite, sin, sqrt, tanh

from controllers.common import SWITCHES
from controllers.kernel import DT_MAX_S, DT_MIN_S, LIFT_MIN_FRACTION
from controllers.params import ModelParams
from controllers.types import Vec3
from sim_bridge.params import VehicleParams

_PI = math.pi
_TWO_PI = 2.0 * math.pi


def clamp_dt(dt_s: float) -> float:
    """dt [s] into [DT_MIN_S, DT_MAX_S]; NaN and non-positive values give DT_MIN_S."""
    if not dt_s >= DT_MIN_S:  # also catches NaN
        return DT_MIN_S
    if dt_s > DT_MAX_S:
        return DT_MAX_S
    return dt_s


def wrap_pi(a: float) -> float:
    """Angle [rad] into [-pi, pi) (yaw errors)."""
    if -_PI <= a < _PI:
        return a
    return (a + _PI) % _TWO_PI - _PI


def switch(s: float, eps: float, kind: str = "tanh") -> float:
    """The sliding-mode switch: tanh(s / eps) (the paper's Remark 4, SPEC departure 6) or the
    printed sign(s) (eqs. 26, 28, 31, 32, 38), kept so its chattering can be shown.
    sign(0) = 0."""
    if kind == "tanh":
        return tanh(s / eps)
    if kind == "sign":
        return 1.0 if s > 0.0 else -1.0 if s < 0.0 else 0.0
    raise ValueError(f"unknown switch {kind!r}; valid: {', '.join(SWITCHES)}")


def project(value: float, lo: float, hi: float) -> float:
    """Projection onto [lo, hi] (SPEC departure 7). Applied after each Euler step of an
    adaptive law, it is the discrete form of the projection operator: inside the bounds the
    law is unchanged, at a bound the outward part of the derivative is removed."""
    return lo if value < lo else hi if value > hi else value


def thrust_and_angles(v1: float, v2: float, v3: float, psi_d: float, mass_kg: float,
                      g_m_s2: float, thrust_max_n: float, tan_tilt_max: float):
    """Paper eqs. 10 and 20 with SPEC departure 8's limits.

    (v1, v2, v3) are the position layer's virtual accelerations [m/s^2] in NWU, psi_d the
    desired yaw [rad]. Limits, in PX4's order of priority:
      1. v3 + g >= LIFT_MIN_FRACTION * g (eq. 20 divides by it);
      2. tilt: the horizontal part is scaled so the thrust direction is within tilt_max of up;
      3. thrust: if m |a| > thrust_max, the vertical part is kept (up to thrust_max / m) and the
         horizontal part shortened to what is left.
    With v3 + g > 0 the arctangents of eq. 20 are exact inverses of eq. 9 (no quadrant issue).

    Returns (u1 [N], phi_d [rad], theta_d [rad], saturated) where saturated says a limit acted.
    """
    sat = False
    w = v3 + g_m_s2
    w_min = LIFT_MIN_FRACTION * g_m_s2
    if w < w_min:
        w = w_min
        sat = True
    h2 = v1 * v1 + v2 * v2
    h_max = w * tan_tilt_max
    if h2 > h_max * h_max:
        k = h_max / sqrt(h2)
        v1 *= k
        v2 *= k
        h2 = h_max * h_max
        sat = True
    a_max = thrust_max_n / mass_kg
    a2 = h2 + w * w
    if a2 > a_max * a_max:
        sat = True
        if w >= a_max:
            w = a_max
            v1 = v2 = 0.0
        else:
            k = sqrt(a_max * a_max - w * w) / sqrt(h2)
            v1 *= k
            v2 *= k
        a2 = a_max * a_max
    cp, sp = cos(psi_d), sin(psi_d)
    theta_d = atan((v1 * cp + v2 * sp) / w)
    phi_d = atan(cos(theta_d) * (v1 * sp - v2 * cp) / w)
    return mass_kg * sqrt(a2), phi_d, theta_d, sat


class CommandFilter:
    """Critically damped second-order filter on (phi_d, theta_d), as in command-filtered
    backstepping: x'' = wn^2 (r - x) - 2 wn x'. It gives the attitude layer desired angles
    with consistent first and second derivatives, which eq. 20 alone does not provide.

    Discretised exactly for an input held over the step (the critically damped solution),
    so it is stable for any dt. Its group delay for slow inputs is 2 / wn [s]; wn is a gain
    (`filter_wn_rad_s`). The first sample initialises the filter at rest on its input.
    Note the second derivative has a direct feed-through from the input (x'' = wn^2 (r - x)
    - ...): an input that jumps every tick (sign switching in the position layer) reaches the
    moments at wn^2 times the jump.

    The compiled laws use controllers.kernel.command_filter, the same arithmetic;
    tests/test_controllers_reference.py pins the two.
    """

    __slots__ = ("wn", "_s", "_prev", "_dt", "_ewt")

    def __init__(self, wn_rad_s: float):
        if not (wn_rad_s > 0.0 and isfinite(wn_rad_s)):
            raise ValueError(f"command filter natural frequency must be > 0, not {wn_rad_s!r}")
        self.wn = wn_rad_s
        self._dt = -1.0
        self._ewt = 0.0
        self.reset()

    def reset(self) -> None:
        self._s = None  # (phi, phi_dot, theta, theta_dot), None before the first sample
        self._prev = None

    @property
    def started(self) -> bool:
        return self._s is not None

    @property
    def state(self) -> tuple[float, float, float, float]:
        """(phi [rad], phi_dot [rad/s], theta [rad], theta_dot [rad/s]); zeros before start."""
        return self._s if self._s is not None else (0.0, 0.0, 0.0, 0.0)

    def update(self, phi_r: float, theta_r: float, dt_s: float):
        """Advance by dt_s with inputs (phi_r, theta_r) [rad]. Returns
        (phi, phi_dot, phi_ddot, theta, theta_dot, theta_ddot) [rad, rad/s, rad/s^2]."""
        s = self._s
        self._prev = s
        if s is None:
            self._s = (phi_r, 0.0, theta_r, 0.0)
            return phi_r, 0.0, 0.0, theta_r, 0.0, 0.0
        wn = self.wn
        if dt_s != self._dt:
            self._dt = dt_s
            self._ewt = exp(-wn * dt_s)
        ewt = self._ewt
        wdt = wn * dt_s
        xp, vp, xt, vt = s
        # error e = x - r: e(t) = (e0 + (v0 + wn e0) t) exp(-wn t), v(t) = (v0 - wn (v0 + wn e0) t) exp(-wn t)
        e0 = xp - phi_r
        b = vp + wn * e0
        e1 = (e0 + b * dt_s) * ewt
        v1 = (vp - wdt * b) * ewt
        e0 = xt - theta_r
        b = vt + wn * e0
        e2 = (e0 + b * dt_s) * ewt
        v2 = (vt - wdt * b) * ewt
        x1 = phi_r + e1
        x2 = theta_r + e2
        self._s = (x1, v1, x2, v2)
        return x1, v1, -wn * (wn * e1 + 2.0 * v1), x2, v2, -wn * (wn * e2 + 2.0 * v2)

    def undo(self) -> None:
        """Take back the last `update` (a controller whose output turned out non-finite
        must leave its state as it was)."""
        self._s = self._prev


class RotorModel:
    """Inverse mixing with the controller's model (kp, cd, arm; SPEC eqs. 3-7, departure 4),
    used for three things: the rotor-speed sum omega_r = w1 - w2 + w3 - w4 [rad/s] that the
    gyroscopic drift term needs (estimated from the controller's own previous command, since
    rotor speeds are not measured); whether a command asks a rotor for more than it has; and
    yaw priority. Yaw authority is tiny (cd / kp ~ 0.011 m: about 0.05 N m, 7 rad/s^2, at
    hover), and the vehicle clips each rotor on its own, so a large yaw demand would take
    thrust and roll/pitch with it. Like PX4's mixer, `shape` therefore gives up yaw first: u4
    is cut to the range that keeps every rotor within [0, w_max^2] for the commanded thrust
    and roll/pitch moments.

    The compiled laws use controllers.kernel.rotor_shape, the same arithmetic;
    tests/test_controllers_reference.py pins the two."""

    __slots__ = ("inv_kp", "inv_kl", "inv_cd", "w2_max", "limited")

    def __init__(self, model: ModelParams):
        self.inv_kp = 1.0 / model.kp_n_s2
        self.inv_kl = 1.0 / (model.kp_n_s2 * model.arm_m)
        self.inv_cd = 1.0 / model.cd_nm_s2
        self.w2_max = model.rotor_speed_max_rad_s ** 2 if model.rotor_limits else math.inf
        self.limited = model.rotor_limits  # else the autopilot allocates: nothing to cut or flag

    def omega_r(self, u1: float, u2: float, u3: float, u4: float):
        """(omega_r [rad/s], rotor_saturated) for command (u1 [N], u2, u3, u4 [N m]), each
        squared speed clipped to [0, w_max^2] as the vehicle's mixer does."""
        wr, clipped = self._speeds(u1 * self.inv_kp, u2 * self.inv_kl, u3 * self.inv_kl,
                                   u4 * self.inv_cd)
        return wr, clipped and self.limited

    def _speeds(self, a: float, b: float, c: float, d: float):
        """(omega_r, whether a squared speed was clipped to [0, w_max^2]) for the scaled
        command a = u1 / kp, b = u2 / kl, c = u3 / kl, d = u4 / cd."""
        s24 = 0.5 * (a + d)
        s13 = 0.5 * (a - d)
        top = self.w2_max
        ws = [0.5 * (s13 - c), 0.5 * (s24 - b), 0.5 * (s13 + c), 0.5 * (s24 + b)]
        clipped = False
        for i, w in enumerate(ws):
            if w < 0.0 or w > top:
                ws[i] = 0.0 if w < 0.0 else top
                clipped = True
        w1, w2, w3, w4 = ws
        return sqrt(w1) - sqrt(w2) + sqrt(w3) - sqrt(w4), clipped

    def shape(self, u1: float, u2: float, u3: float, u4: float):
        """Yaw priority, then omega_r: returns (u4 [N m] limited, omega_r [rad/s], saturated),
        saturated when yaw had to be cut or a rotor is still out of range (then the thrust or
        roll/pitch demand itself is infeasible, and u4 is put mid-window)."""
        a = u1 * self.inv_kp
        b = u2 * self.inv_kl
        c = u3 * self.inv_kl
        d = u4 * self.inv_cd
        top4 = 4.0 * self.w2_max
        ab = b if b > 0.0 else -b
        ac = c if c > 0.0 else -c
        # w1, w3 = (a - d)/4 -+ c/2 and w2, w4 = (a + d)/4 -+ b/2 must lie in [0, w_max^2]
        lo = a + 2.0 * ac - top4
        lo2 = 2.0 * ab - a
        if lo2 > lo:
            lo = lo2
        hi = a - 2.0 * ac
        hi2 = top4 - a - 2.0 * ab
        if hi2 < hi:
            hi = hi2
        limited = self.limited
        if lo <= d <= hi or not limited:
            sat = False
        else:
            sat = True
            d = (lo if d < lo else hi) if lo <= hi else 0.5 * (lo + hi)
            u4 = d / self.inv_cd
        wr, clipped = self._speeds(a, b, c, d)
        return u4, wr, sat or (clipped and limited)


def body_rates(phi: float, theta: float, dphi: float, dtheta: float, dpsi: float) -> Vec3:
    """omega_B = W(eta) eta_dot, W = [[1, 0, -s_th], [0, c_phi, s_phi c_th], [0, -s_phi, c_phi c_th]]
    (SPEC "Frames and state"). Written here because controllers never import quadlink; the
    property tests check it against quadlink.base.frames."""
    sf, cf = sin(phi), cos(phi)
    st, ct = sin(theta), cos(theta)
    return (dphi - st * dpsi, cf * dtheta + sf * ct * dpsi, -sf * dtheta + cf * ct * dpsi)


# the vehicle's mixer (sim_bridge.kernel.mix, compiled), in plain Python


def rotor_speeds_sq(u1: float, u2: float, u3: float, u4: float, p: VehicleParams):
    """Inverse mixing: the squared rotor speeds [rad^2/s^2] that give (u1..u4), unclipped."""
    a = u1 / p.kp_n_s2
    kl = p.kp_n_s2 * p.arm_m
    b = u2 / kl
    c = u3 / kl
    dd = u4 / p.cd_nm_s2
    s24 = 0.5 * (a + dd)
    s13 = 0.5 * (a - dd)
    return (0.5 * (s13 - c), 0.5 * (s24 - b), 0.5 * (s13 + c), 0.5 * (s24 + b))


def forces_from_speeds_sq(w_sq, p: VehicleParams):
    """Forward mixing: (u1, u2, u3, u4, omega_r) from squared rotor speeds."""
    w1, w2, w3, w4 = w_sq
    kp, kl, cd = p.kp_n_s2, p.kp_n_s2 * p.arm_m, p.cd_nm_s2
    wr = sqrt(w1) - sqrt(w2) + sqrt(w3) - sqrt(w4)
    return (kp * (w1 + w2 + w3 + w4), kl * (w4 - w2), kl * (w3 - w1),
            cd * (w2 + w4 - w1 - w3), wr)
