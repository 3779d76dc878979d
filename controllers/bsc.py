"""Backstepping controller (BSC): the paper's Lemma 1 applied per axis, eqs. 19 and 23, with
SPEC.md departure 5 (eq. 19's form of the law, exact cancellation of the model's drift).

Per axis, with e = q - q_d (yaw error wrapped to [-pi, pi)):

    nu = -e - a0 e_dot + q_dd_d - a1 (e_dot + a0 e)            Lemma 1, eq. 12 / 19
    position  v_i = nu_i + (kf_i / m) q_dot_i                    eq. 19
    attitude  u_j = I_j (nu_j - f_j)                             eq. 23, departure 5

so each error obeys e'' + (a0 + a1) e' + (1 + a0 a1) e = 0 (eq. 16: V2' = -a0 x1^2 -
a1 (x2 + a0 x1)^2). f_j is the model's known drift: gyroscopic coupling, rotor gyroscopic term
with omega_r estimated from the previous command, and angular drag ka_j q_dot|q_dot| / I_j
(departure 2). Thrust and desired roll/pitch come from eqs. 10 and 20 (`common`), the desired
roll/pitch derivatives from the command filter. The rate setpoint is the backstepping virtual
rate eta_dot_d - a0 e mapped to FLU body rates through W(eta) at the current attitude.
Command.att_d_euler_rad is what the attitude layer tracks: the filtered (phi_d, theta_d) and
the reference's psi_d. The reference's jerk is not used (the filter supplies the derivatives).
"""
from __future__ import annotations

from dataclasses import dataclass
from math import atan, cos, isfinite, pi, sin, sqrt

from .common import (DIAG_OK, DIAG_SAT, DT_MAX_S, DT_MIN_S, ControllerBase, new_command,
                     thrust_and_angles, wrap_pi)
from .params import ModelParams
from .types import Command, Reference, State


def _positive3(name: str, v) -> None:
    if len(v) != 3 or not all(isinstance(x, (int, float)) and x > 0.0 and isfinite(x) for x in v):
        raise ValueError(f"{name} must be three positive finite numbers, not {v!r}")


@dataclass(frozen=True, slots=True)
class BscGains:
    """Lemma 1 gains per axis, (x, y, z) for position and (phi, theta, psi) for attitude.
    Units: with the paper's unit coefficient on e, a0 and a1 are rates [1/s]."""

    a0_pos_1_s: tuple = (3.0, 3.0, 3.0)
    a1_pos_1_s: tuple = (3.0, 3.0, 3.0)
    a0_att_1_s: tuple = (15.0, 15.0, 6.0)
    a1_att_1_s: tuple = (15.0, 15.0, 6.0)
    filter_wn_rad_s: float = 50.0

    def __post_init__(self):
        for n in ("a0_pos_1_s", "a1_pos_1_s", "a0_att_1_s", "a1_att_1_s"):
            _positive3(n, getattr(self, n))
        if not (self.filter_wn_rad_s > 0.0 and isfinite(self.filter_wn_rad_s)):
            raise ValueError(f"filter_wn_rad_s must be > 0, not {self.filter_wn_rad_s!r}")


class BSC(ControllerBase):
    """Backstepping controller (Lemma 1; eqs. 10, 19, 20, 23). No internal estimates."""

    name = "bsc"

    def __init__(self, model: ModelParams, gains: BscGains | None = None):
        gains = BscGains() if gains is None else gains
        if not isinstance(gains, BscGains):
            raise TypeError(f"BSC needs BscGains, not {type(gains).__name__}")
        super().__init__(model, gains)
        self.set_gains(gains)

    def set_gains(self, gains: BscGains) -> None:
        """Swap gains (PX4 style setter). The filter frequency is fixed at construction."""
        if not isinstance(gains, BscGains):
            raise TypeError(f"BSC needs BscGains, not {type(gains).__name__}")
        self.gains = gains
        self._gk = gains.a0_pos_1_s + gains.a1_pos_1_s + gains.a0_att_1_s + gains.a1_att_1_s
        self._drag = self._kfm + self._kai

    def update(self, state: State, reference: Reference, dt: float) -> Command:
        """One control step: state and reference at this instant, dt [s] since the last."""
        x, y, z = state.pos_w_m
        vx, vy, vz = state.vel_w_m_s
        phi, th, psi = state.euler_rad
        dphi, dth, dpsi = state.euler_rate_rad_s
        xd, yd, zd = reference.pos_w_m
        vxd, vyd, vzd = reference.vel_w_m_s
        axd, ayd, azd = reference.acc_w_m_s2
        psid = reference.yaw_rad
        dpsid = reference.yaw_rate_rad_s
        ddpsid = reference.yaw_acc_rad_s2
        if not isfinite(x + y + z + vx + vy + vz + phi + th + psi + dphi + dth + dpsi + xd + yd + zd
                        + vxd + vyd + vzd + axd + ayd + azd + psid + dpsid + ddpsid):
            return self._hold(state, reference)
        if not dt >= DT_MIN_S:  # clamp_dt, written out (as are the common cases of
            dt = DT_MIN_S       # thrust_and_angles and wrap_pi below: calls cost here)
        elif dt > DT_MAX_S:
            dt = DT_MAX_S

        # position layer, eq. 19: nu = -e - a0 e' + q_dd_d - a1 (e' + a0 e); v = nu + (kf/m) q'
        a0x, a0y, a0z, a1x, a1y, a1z, a0f, a0t, a0s, a1f, a1t, a1s = self._gk
        kfx, kfy, kfz, kax, kay, kaz = self._drag
        m, g, tmax, ttilt, ix, iy, iz, cg1, cg2, cg3, jr1, jr2 = self._k
        ex = x - xd
        ey = y - yd
        ez = z - zd
        dex = vx - vxd
        dey = vy - vyd
        dez = vz - vzd
        v1 = -ex - a0x * dex + axd - a1x * (dex + a0x * ex) + kfx * vx
        v2 = -ey - a0y * dey + ayd - a1y * (dey + a0y * ey) + kfy * vy
        v3 = -ez - a0z * dez + azd - a1z * (dez + a0z * ez) + kfz * vz
        w_min, a2_max = self._limits
        w = v3 + g
        h2 = v1 * v1 + v2 * v2
        h_max = w * ttilt
        a2 = h2 + w * w
        if w < w_min or h2 > h_max * h_max or a2 > a2_max:
            u1, phi_r, th_r, sat = thrust_and_angles(v1, v2, v3, psid, m, g, tmax, ttilt)
        else:  # no limit acts: thrust_and_angles' own arithmetic
            sat = False
            cp = cos(psid)
            sp = sin(psid)
            th_r = atan((v1 * cp + v2 * sp) / w)
            phi_r = atan(cos(th_r) * (v1 * sp - v2 * cp) / w)
            u1 = m * sqrt(a2)
        # command filter on (phi_d, theta_d): CommandFilter.update written out; its new state
        # is stored only once the command is known to be finite (no undo needed)
        fs = self._fs
        if fs is None:  # first sample: at rest on its input
            phid, dphid, ddphid, thd, dthd, ddthd = phi_r, 0.0, 0.0, th_r, 0.0, 0.0
        else:
            fdt, ewt, wdt, wn, nwn = self._fk
            if dt != fdt:
                ewt, wdt = self._filter_constants(dt)
            xp, vp, xt, vt = fs
            e0 = xp - phi_r
            b = vp + wn * e0
            e1 = (e0 + b * dt) * ewt
            dphid = (vp - wdt * b) * ewt
            e0 = xt - th_r
            b = vt + wn * e0
            e2 = (e0 + b * dt) * ewt
            dthd = (vt - wdt * b) * ewt
            phid = phi_r + e1
            thd = th_r + e2
            ddphid = nwn * (wn * e1 + 2.0 * dphid)
            ddthd = nwn * (wn * e2 + 2.0 * dthd)

        # attitude layer, eq. 23 with departure 5: u = I (nu - f)
        wr = self._wr
        ef = phi - phid
        et = th - thd
        es = psi - psid
        if not -pi <= es < pi:
            es = wrap_pi(es)
        def_ = dphi - dphid
        det = dth - dthd
        des = dpsi - dpsid
        u2 = ix * (-ef - a0f * def_ + ddphid - a1f * (def_ + a0f * ef)
                   - cg1 * dth * dpsi + jr1 * dth * wr + kax * dphi * abs(dphi))
        u3 = iy * (-et - a0t * det + ddthd - a1t * (det + a0t * et)
                   - cg2 * dphi * dpsi - jr2 * dphi * wr + kay * dth * abs(dth))
        u4 = iz * (-es - a0s * des + ddpsid - a1s * (des + a0s * es)
                   - cg3 * dphi * dth + kaz * dpsi * abs(dpsi))

        # rate setpoint: the virtual rate eta_dot_d - a0 e, through W(eta)
        rf = dphid - a0f * ef
        rt = dthd - a0t * et
        rs = dpsid - a0s * es
        sf = sin(phi)
        cf = cos(phi)
        st = sin(th)
        ct = cos(th)
        p = rf - st * rs
        q = cf * rt + sf * ct * rs
        r = cf * ct * rs - sf * rt

        if not isfinite(u1 + u2 + u3 + u4 + p + q + r + phid + thd):
            return self._hold(state, reference, "command")  # finite but absurd inputs overflowed

        # yaw gives way first, then omega_r for the next update: RotorModel.shape written out
        ikp, ikl, icd, top, top4 = self._rk
        a = u1 * ikp
        b = u2 * ikl
        c = u3 * ikl
        d = u4 * icd
        ab2 = 2.0 * (b if b > 0.0 else -b)
        ac2 = 2.0 * (c if c > 0.0 else -c)
        lo = a + ac2 - top4
        lo2 = ab2 - a
        if lo2 > lo:
            lo = lo2
        hi = a - ac2
        hi2 = top4 - a - ab2
        if hi2 < hi:
            hi = hi2
        if not lo <= d <= hi:
            sat = True
            d = (lo if d < lo else hi) if lo <= hi else 0.5 * (lo + hi)
            u4 = d / icd
        s24 = 0.5 * (a + d)
        s13 = 0.5 * (a - d)
        w1 = 0.5 * (s13 - c)
        w2 = 0.5 * (s24 - b)
        w3 = 0.5 * (s13 + c)
        w4 = 0.5 * (s24 + b)
        if (w1 < 0.0 or w1 > top or w2 < 0.0 or w2 > top
                or w3 < 0.0 or w3 > top or w4 < 0.0 or w4 > top):
            sat = True  # a rotor out of range: clipped as the vehicle's mixer does
            w1 = 0.0 if w1 < 0.0 else top if w1 > top else w1
            w2 = 0.0 if w2 < 0.0 else top if w2 > top else w2
            w3 = 0.0 if w3 < 0.0 else top if w3 > top else w3
            w4 = 0.0 if w4 < 0.0 else top if w4 > top else w4
        wr = sqrt(w1) - sqrt(w2) + sqrt(w3) - sqrt(w4)
        if not isfinite(u4 + wr):  # absurd moments overflowed in the rotor model
            return self._hold(state, reference, "command")
        cmd = new_command(u1, (u2, u3, u4), (phid, thd, psid), (p, q, r), DIAG_SAT if sat else DIAG_OK)
        self._fs = (phid, dphid, thd, dthd)
        self._wr = wr
        self._last = cmd
        self._sat = sat
        self._held = False
        self._dt = dt
        self._updates += 1
        return cmd
