"""Adaptive backstepping sliding-mode control: ABSMC (paper eqs. 26-31) and the extended ABSMC
with online drag estimates (eqs. 32-38, Assumption 2), with SPEC.md departures 5-7.

Per axis, with e = q - q_d (yaw error wrapped) and the sliding surface S = c0 e + e_dot:

    nu = -e - c0 e_dot + q_dd_d - c1_hat sw(S)                       eqs. 26, 28, 31
    sw(S) = tanh(S / eps) (Remark 4, departure 6) or sign(S)
    dc1_hat/dt = r |S|                                                eq. 27

    ABSMC     position  v_i = nu_i + (kf_i / m) q_dot_i               eqs. 26, 28
              attitude  u_j = I_j (nu_j - f_j)                        eq. 31, departure 5
    extended  position  v_i = nu_i + rho_i q_dot_i,   drho_i/dt = -gamma_i S_i q_dot_i       eqs. 32, 33
              attitude  u_j = I_j (nu_j - f_j^0 + rho_j w_j), w_j = q_dot_j |q_dot_j|,
                        drho_j/dt = -gamma_j S_j w_j                                          eq. 38

f_j is the model's known attitude drift (gyroscopic coupling, rotor gyroscopic term with
omega_r estimated from the previous command, angular drag ka_j w_j / I_j); f_j^0 is f_j without
the drag, whose coefficient ka_j / I_j the extended law estimates as rho_j (rho_i estimates
kf_i / m). With these, S_dot = -e - c1_hat sw(S) + d + (rho - k/m) w, and the paper's
Lyapunov functions (V3 + c1_tilde^2 / 2r, V4 = V3 + rho_tilde^2 / 2 gamma, eqs. 34-37) give
the laws above; gamma = 1 is the paper's.

Departure 7: every estimate is projected onto its bounds (c1_hat in [0, c1_max], rho in
[rho_min, rho_max]) and adaptation is frozen while thrust, tilt or a rotor is saturated (the
command then is not what the law assumed was applied). Estimates are part of the controller's
state with explicit derivatives (`c1_hat_dot`, `rho_dot`): each update first advances them by
dt times the derivative computed at the previous update (forward Euler), then projects.
Initial values: c1_hat = the gains' c1_init; rho = what the model says (kf/m, ka/I), clipped
into the bounds.
"""
from __future__ import annotations

from dataclasses import dataclass
from math import cos, isfinite, sin, tanh

from .common import SWITCHES, ControllerBase, ControllerStatus, clamp_dt, thrust_and_angles, wrap_pi
from .params import ModelParams
from .types import Command, Diagnostics, Reference, State


def c1_hat_dot(r: float, s: float) -> float:
    """Eq. 27: dc1_hat/dt = r |S|."""
    return r * abs(s)


def rho_dot(gamma: float, s: float, regressor: float) -> float:
    """Eqs. 33, 38: drho/dt = -gamma S w (w = q_dot for position, q_dot|q_dot| for attitude)."""
    return -gamma * s * regressor


def _check3(name: str, v, allow_zero: bool = False) -> None:
    ok = len(v) == 3 and all(isinstance(x, (int, float)) and isfinite(x)
                             and (x >= 0.0 if allow_zero else x > 0.0) for x in v)
    if not ok:
        kind = "non-negative" if allow_zero else "positive"
        raise ValueError(f"{name} must be three {kind} finite numbers, not {v!r}")


@dataclass(frozen=True, slots=True)
class AbsmcGains:
    """ABSMC gains per axis, (x, y, z) for position and (phi, theta, psi) for attitude.

    c0: sliding-surface slope [1/s]. eps: boundary-layer width of tanh(S/eps), in the units of
    S ([m/s] position, [rad/s] attitude). c1_init: initial switching gain c1_hat [m/s^2 or
    rad/s^2], r: its adaptation rate [1/s^2] (eq. 27), c1_max: its projection bound.
    """

    c0_pos_1_s: tuple = (2.0, 2.0, 2.0)
    c0_att_1_s: tuple = (20.0, 20.0, 8.0)
    eps_pos_m_s: tuple = (0.1, 0.1, 0.1)
    eps_att_rad_s: tuple = (0.1, 0.1, 0.1)
    c1_init_pos_m_s2: tuple = (0.5, 0.5, 0.5)
    c1_init_att_rad_s2: tuple = (5.0, 5.0, 2.0)
    r_pos_1_s2: tuple = (1.0, 1.0, 1.0)
    r_att_1_s2: tuple = (1.0, 1.0, 1.0)
    c1_max_pos_m_s2: float = 3.0
    c1_max_att_rad_s2: float = 30.0
    switch: str = "tanh"
    filter_wn_rad_s: float = 60.0

    def __post_init__(self):
        for n in ("c0_pos_1_s", "c0_att_1_s", "eps_pos_m_s", "eps_att_rad_s"):
            _check3(n, getattr(self, n))
        for n in ("c1_init_pos_m_s2", "c1_init_att_rad_s2", "r_pos_1_s2", "r_att_1_s2"):
            _check3(n, getattr(self, n), allow_zero=True)
        for n, init in (("c1_max_pos_m_s2", self.c1_init_pos_m_s2),
                        ("c1_max_att_rad_s2", self.c1_init_att_rad_s2)):
            v = getattr(self, n)
            if not (isfinite(v) and v >= max(init)):
                raise ValueError(f"{n} must be finite and >= the initial c1_hat {max(init)!r}, not {v!r}")
        if self.switch not in SWITCHES:
            raise ValueError(f"unknown switch {self.switch!r}; valid: {', '.join(SWITCHES)}")
        if not (self.filter_wn_rad_s > 0.0 and isfinite(self.filter_wn_rad_s)):
            raise ValueError(f"filter_wn_rad_s must be > 0, not {self.filter_wn_rad_s!r}")


@dataclass(frozen=True, slots=True)
class AbsmcExtGains(AbsmcGains):
    """Extended ABSMC: AbsmcGains plus the drag-estimate adaptation (eqs. 33, 38).

    gamma_pos: rate of drho/dt = -gamma S q_dot [1/m^2]; gamma_att: of drho/dt = -gamma S
    q_dot|q_dot| [s^2/rad^4]. rho bounds: position rho estimates kf/m [1/s], attitude rho
    estimates ka/I [1/rad].
    """

    gamma_pos_1_m2: tuple = (1.0, 1.0, 1.0)
    gamma_att_s2_rad4: tuple = (1.0, 1.0, 1.0)
    rho_min_pos_1_s: float = 0.0
    rho_max_pos_1_s: float = 5.0
    rho_min_att_1_rad: float = 0.0
    rho_max_att_1_rad: float = 200.0

    def __post_init__(self):
        AbsmcGains.__post_init__(self)
        _check3("gamma_pos_1_m2", self.gamma_pos_1_m2, allow_zero=True)
        _check3("gamma_att_s2_rad4", self.gamma_att_s2_rad4, allow_zero=True)
        for lo, hi in (("rho_min_pos_1_s", "rho_max_pos_1_s"), ("rho_min_att_1_rad", "rho_max_att_1_rad")):
            a, b = getattr(self, lo), getattr(self, hi)
            if not (isfinite(a) and isfinite(b) and a < b):
                raise ValueError(f"need finite {lo} < {hi}, not {a!r}, {b!r}")


class ABSMC(ControllerBase):
    """Adaptive backstepping sliding-mode controller (eqs. 26-31), drag known."""

    name = "absmc"
    _gains_cls = AbsmcGains
    _extended = False

    def __init__(self, model: ModelParams, gains: AbsmcGains | None = None):
        gains = self._gains_cls() if gains is None else gains
        if type(gains) is not self._gains_cls:
            raise TypeError(f"{type(self).__name__} needs {self._gains_cls.__name__}, not {type(gains).__name__}")
        super().__init__(model, gains)
        self.set_gains(gains)
        self._reset_law()

    def set_gains(self, gains: AbsmcGains) -> None:
        """Swap gains (PX4 style setter); estimates are kept, then projected onto the new
        bounds at the next update. The filter frequency is fixed at construction."""
        self.gains = g = gains
        self._c0 = g.c0_pos_1_s + g.c0_att_1_s
        self._ieps = tuple(1.0 / e for e in g.eps_pos_m_s + g.eps_att_rad_s)
        self._r = g.r_pos_1_s2 + g.r_att_1_s2
        self._cmax = (g.c1_max_pos_m_s2,) * 3 + (g.c1_max_att_rad_s2,) * 3
        self._sign = g.switch == "sign"
        if self._extended:
            self._gam = g.gamma_pos_1_m2 + g.gamma_att_s2_rad4
            self._rlo = (g.rho_min_pos_1_s,) * 3 + (g.rho_min_att_1_rad,) * 3
            self._rhi = (g.rho_max_pos_1_s,) * 3 + (g.rho_max_att_1_rad,) * 3

    def _initial_rho(self) -> tuple:
        raw = self._kfm + self._kai
        if not self._extended:
            return raw
        return tuple(lo if v < lo else hi if v > hi else v for v, lo, hi in zip(raw, self._rlo, self._rhi))

    def _reset_law(self) -> None:
        g = self.gains
        self._c1 = g.c1_init_pos_m_s2 + g.c1_init_att_rad_s2
        self._c1dot = (0.0,) * 6
        self._rho = self._initial_rho()
        self._rhodot = (0.0,) * 6
        self._s = (0.0,) * 6

    @property
    def c1_hat(self) -> tuple:
        return self._c1

    @property
    def rho(self) -> tuple:
        """Drag coefficients in use: estimates (extended) or the model's (plain ABSMC)."""
        return self._rho

    @property
    def status(self) -> ControllerStatus:
        return ControllerStatus(**self._status_common(), c1_hat=self._c1, c1_hat_dot=self._c1dot,
                                rho=self._rho if self._extended else None,
                                rho_dot=self._rhodot if self._extended else None)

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
        dt = clamp_dt(dt)
        ext = self._extended

        # advance the estimates over the last interval (forward Euler), then project
        if self._updates:
            cm = self._cmax
            c1x, c1y, c1z, c1f, c1t, c1s = [
                0.0 if v < 0.0 else hi if v > hi else v
                for v, hi in zip([c + dt * d for c, d in zip(self._c1, self._c1dot)], cm)]
            if ext:
                rx, ry, rz, rf_, rt_, rs_ = [
                    lo if v < lo else hi if v > hi else v
                    for v, lo, hi in zip([c + dt * d for c, d in zip(self._rho, self._rhodot)],
                                         self._rlo, self._rhi)]
            else:
                rx, ry, rz, rf_, rt_, rs_ = self._rho
        else:
            c1x, c1y, c1z, c1f, c1t, c1s = self._c1
            rx, ry, rz, rf_, rt_, rs_ = self._rho

        c0x, c0y, c0z, c0f, c0t, c0s = self._c0
        iex, iey, iez, ief, iet, ies = self._ieps

        # position layer: S = c0 e + e', nu = -e - c0 e' + q_dd_d - c1_hat sw(S)   (eqs. 26, 28)
        ex, dex = x - xd, vx - vxd
        ey, dey = y - yd, vy - vyd
        ez, dez = z - zd, vz - vzd
        sx = c0x * ex + dex
        sy = c0y * ey + dey
        sz = c0z * ez + dez
        if self._sign:
            wx = (sx > 0.0) - (sx < 0.0)
            wy = (sy > 0.0) - (sy < 0.0)
            wz = (sz > 0.0) - (sz < 0.0)
        else:
            wx, wy, wz = tanh(sx * iex), tanh(sy * iey), tanh(sz * iez)
        v1 = -ex - c0x * dex + axd - c1x * wx + rx * vx
        v2 = -ey - c0y * dey + ayd - c1y * wy + ry * vy
        v3 = -ez - c0z * dez + azd - c1z * wz + rz * vz
        u1, phi_r, th_r, sat = thrust_and_angles(v1, v2, v3, psid, self._m, self._g,
                                                 self._thrust_max, self._tan_tilt)
        phid, dphid, ddphid, thd, dthd, ddthd = self._filter.update(phi_r, th_r, dt)

        # attitude layer (eqs. 31, 38): u = I (nu - f), drag part of f from rho
        ef, def_ = phi - phid, dphi - dphid
        et, det = th - thd, dth - dthd
        es, des = wrap_pi(psi - psid), dpsi - dpsid
        sf_ = c0f * ef + def_
        st_ = c0t * et + det
        ss_ = c0s * es + des
        if self._sign:
            wf = (sf_ > 0.0) - (sf_ < 0.0)
            wt = (st_ > 0.0) - (st_ < 0.0)
            ws = (ss_ > 0.0) - (ss_ < 0.0)
        else:
            wf, wt, ws = tanh(sf_ * ief), tanh(st_ * iet), tanh(ss_ * ies)
        nuf = -ef - c0f * def_ + ddphid - c1f * wf
        nut = -et - c0t * det + ddthd - c1t * wt
        nus = -es - c0s * des + ddpsid - c1s * ws
        gf, gt, gs = dphi * abs(dphi), dth * abs(dth), dpsi * abs(dpsi)
        wr = self._wr
        ff = self._cg1 * dth * dpsi - self._jr1 * dth * wr - rf_ * gf
        ft = self._cg2 * dphi * dpsi + self._jr2 * dphi * wr - rt_ * gt
        fs = self._cg3 * dphi * dth - rs_ * gs
        u2 = self._ix * (nuf - ff)
        u3 = self._iy * (nut - ft)
        u4 = self._iz * (nus - fs)

        # rate setpoint: eta_dot_d - c0 e (the virtual rate that makes S = 0), through W(eta)
        pf = dphid - c0f * ef
        pt = dthd - c0t * et
        ps = dpsid - c0s * es
        snf, csf = sin(phi), cos(phi)
        snt, cst = sin(th), cos(th)
        p = pf - snt * ps
        q = csf * pt + snf * cst * ps
        r = -snf * pt + csf * cst * ps

        if not isfinite(u1 + u2 + u3 + u4 + p + q + r + phid + thd):
            self._filter.undo()  # finite but absurd inputs overflowed: change nothing
            return self._hold(state, reference, "command")
        wr_next, rotor_sat = self._rotors.omega_r(u1, u2, u3, u4)
        sat = sat or rotor_sat

        c1 = (c1x, c1y, c1z, c1f, c1t, c1s)
        s = (sx, sy, sz, sf_, st_, ss_)
        if sat:  # departure 7: no adaptation on a command the vehicle cannot follow
            self._c1dot = self._rhodot = (0.0,) * 6
        else:
            rr = self._r
            self._c1dot = (rr[0] * abs(sx), rr[1] * abs(sy), rr[2] * abs(sz),
                           rr[3] * abs(sf_), rr[4] * abs(st_), rr[5] * abs(ss_))
            if ext:
                gm = self._gam
                self._rhodot = (-gm[0] * sx * vx, -gm[1] * sy * vy, -gm[2] * sz * vz,
                                -gm[3] * sf_ * gf, -gm[4] * st_ * gt, -gm[5] * ss_ * gs)
        rho = (rx, ry, rz, rf_, rt_, rs_) if ext else self._rho
        cmd = Command(u1, (u2, u3, u4), (phid, thd, psid), (p, q, r),
                      Diagnostics(s, c1, rho if ext else None, sat, False))
        self._c1 = c1
        self._rho = rho
        self._s = s
        self._wr = wr_next
        self._last = cmd
        self._sat = sat
        self._held = False
        self._dt = dt
        self._updates += 1
        return cmd


class ABSMCExt(ABSMC):
    """Extended ABSMC (eqs. 32-38): ABSMC with the drag coefficients estimated online."""

    name = "absmc-ext"
    _gains_cls = AbsmcExtGains
    _extended = True
