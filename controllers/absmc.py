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
[rho_min, rho_max]) and adaptation is frozen while thrust, tilt, yaw or a rotor is saturated
(the command then is not what the law assumed was applied). Estimates are part of the controller's
state with explicit derivatives (`c1_hat_dot`, `rho_dot`): each update first advances them by
dt times the derivative computed at the previous update (forward Euler), then projects.
Initial values: c1_hat = the gains' c1_init; rho = what the model says (kf/m, ka/I), clipped
into the bounds.

Thrust, desired angles, command filter, omega_r and the non-finite policy are as in BSC
(`controllers.common`). The rate setpoint is eta_dot_d - c0 e (the rate that puts the
attitude on S = 0) through W(eta). With tanh, S never reaches zero, so c1_hat (eq. 27)
grows for ever and its bound c1_max decides the boundary-layer gain c1_hat / eps in the end.
"""
from __future__ import annotations

from dataclasses import dataclass
from math import atan, cos, isfinite, pi, sin, sqrt, tanh

from .common import (DT_MAX_S, DT_MIN_S, SWITCHES, ControllerBase, ControllerStatus, new_command,
                     new_diagnostics, thrust_and_angles, wrap_pi)
from .params import ModelParams
from .types import Command, Reference, State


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
    rad/s^2], r: its adaptation rate [1/s^2] (eq. 27), c1_max: its projection bound (per axis:
    yaw authority is only ~7 rad/s^2 at hover, so the yaw bound is small).

    switch: "tanh" (Remark 4, departure 6) or "sign" (the printed law). sign_in_position:
    with switch = "sign", whether the position layer uses sign too. Default false, so that
    "sign" compares the switches at equal tracking: the printed position-layer sign makes
    phi_d, theta_d jump every tick, and the command filter's second derivative passes the
    jumps to the moments at wn^2 * c1_hat / g (Remark 4's reason for tanh); it then tracks
    differently and saturates the rotors a third to a half of the time (measured effect:
    configs/controllers.toml, [absmc]).
    """

    c0_pos_1_s: tuple = (2.0, 2.0, 2.0)
    c0_att_1_s: tuple = (15.0, 15.0, 5.0)
    eps_pos_m_s: tuple = (0.15, 0.15, 0.15)
    eps_att_rad_s: tuple = (2.0, 2.0, 0.1)
    c1_init_pos_m_s2: tuple = (0.6, 0.6, 0.6)
    c1_init_att_rad_s2: tuple = (30.0, 30.0, 1.0)
    r_pos_1_s2: tuple = (1.0, 1.0, 1.0)
    r_att_1_s2: tuple = (0.1, 0.1, 0.1)
    c1_max_pos_m_s2: tuple = (4.0, 4.0, 4.0)
    c1_max_att_rad_s2: tuple = (40.0, 40.0, 3.0)
    switch: str = "tanh"
    sign_in_position: bool = False
    filter_wn_rad_s: float = 50.0

    def __post_init__(self):
        for n in ("c0_pos_1_s", "c0_att_1_s", "eps_pos_m_s", "eps_att_rad_s"):
            _check3(n, getattr(self, n))
        for n in ("c1_init_pos_m_s2", "c1_init_att_rad_s2", "r_pos_1_s2", "r_att_1_s2"):
            _check3(n, getattr(self, n), allow_zero=True)
        for n, init in (("c1_max_pos_m_s2", self.c1_init_pos_m_s2),
                        ("c1_max_att_rad_s2", self.c1_init_att_rad_s2)):
            v = getattr(self, n)
            _check3(n, v, allow_zero=True)
            if any(hi < lo for hi, lo in zip(v, init)):
                raise ValueError(f"{n} {v!r} must be >= the initial c1_hat {init!r} on every axis")
        if self.switch not in SWITCHES:
            raise ValueError(f"unknown switch {self.switch!r}; valid: {', '.join(SWITCHES)}")
        if not isinstance(self.sign_in_position, bool):
            raise ValueError(f"sign_in_position must be true or false, not {self.sign_in_position!r}")
        if not (self.filter_wn_rad_s > 0.0 and isfinite(self.filter_wn_rad_s)):
            raise ValueError(f"filter_wn_rad_s must be > 0, not {self.filter_wn_rad_s!r}")


@dataclass(frozen=True, slots=True)
class AbsmcExtGains(AbsmcGains):
    """Extended ABSMC: AbsmcGains plus the drag-estimate adaptation (eqs. 33, 38).

    gamma_pos: rate of drho/dt = -gamma S q_dot [1/m^2]; gamma_att: of drho/dt = -gamma S
    q_dot|q_dot| [s^2/rad^4]. rho bounds: position rho estimates kf/m [1/s], attitude rho
    estimates ka/I [1/rad].
    """

    gamma_pos_1_m2: tuple = (50.0, 50.0, 200.0)
    gamma_att_s2_rad4: tuple = (1.0, 1.0, 1.0)
    rho_min_pos_1_s: float = 0.0
    rho_max_pos_1_s: float = 1.0
    rho_min_att_1_rad: float = 0.0
    rho_max_att_1_rad: float = 2.0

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
        """Swap gains (PX4 style setter). Estimates are kept, projected onto the new bounds.
        The command filter's frequency is fixed at construction."""
        if type(gains) is not self._gains_cls:
            raise TypeError(f"{type(self).__name__} needs {self._gains_cls.__name__}, not {type(gains).__name__}")
        self.gains = g = gains
        self._c0 = g.c0_pos_1_s + g.c0_att_1_s
        self._ieps = tuple(1.0 / e for e in g.eps_pos_m_s + g.eps_att_rad_s)
        self._r = g.r_pos_1_s2 + g.r_att_1_s2
        self._cmax = g.c1_max_pos_m_s2 + g.c1_max_att_rad_s2
        self._sign_att = g.switch == "sign"
        self._ext = self._extended  # an instance attribute: loads faster than the class's
        self._sign_pos = self._sign_att and g.sign_in_position
        if self._extended:
            self._ngam = tuple(-v for v in g.gamma_pos_1_m2 + g.gamma_att_s2_rad4)  # -gamma
            self._rbounds = (g.rho_min_pos_1_s, g.rho_max_pos_1_s, g.rho_min_att_1_rad,
                             g.rho_max_att_1_rad)
        if hasattr(self, "_c1"):  # a swap, not the construction: project what we have
            self._c1 = tuple(hi if c > hi else c for c, hi in zip(self._c1, self._cmax))
            if self._extended:
                lp, hp, la, ha = self._rbounds
                self._rho = tuple(max(lo, min(v, hi)) for v, lo, hi in
                                  zip(self._rho, (lp,) * 3 + (la,) * 3, (hp,) * 3 + (ha,) * 3))

    def _initial_rho(self) -> tuple:
        raw = self._kfm + self._kai
        if not self._extended:
            return raw
        lp, hp, la, ha = self._rbounds
        return tuple(max(lo, min(v, hi)) for v, lo, hi in zip(raw, (lp,) * 3 + (la,) * 3, (hp,) * 3 + (ha,) * 3))

    def _reset_law(self) -> None:
        g = self.gains
        self._c1 = g.c1_init_pos_m_s2 + g.c1_init_att_rad_s2
        self._c1dot = (0.0,) * 6
        self._rho = self._initial_rho()
        self._rhodot = (0.0,) * 6
        self._adapting = False

    @property
    def c1_hat(self) -> tuple:
        return self._c1

    @property
    def rho(self) -> tuple:
        """Drag coefficients in use: estimates (extended) or the model's (plain ABSMC)."""
        return self._rho

    @property
    def status(self) -> ControllerStatus:
        z6 = (0.0,) * 6
        return ControllerStatus(**self._status_common(), c1_hat=self._c1,
                                c1_hat_dot=self._c1dot if self._adapting else z6,
                                rho=self._rho if self._extended else None,
                                rho_dot=(self._rhodot if self._adapting else z6) if self._extended else None)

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
        ext = self._ext

        # advance the estimates over the last interval (forward Euler), then project
        c1x, c1y, c1z, c1f, c1t, c1s = self._c1
        rx, ry, rz, rf_, rt_, rs_ = self._rho
        if self._adapting:
            # (conditionals, not min/max: those builtins cost ~0.25 us each here)
            dx_, dy_, dz_, df_, dt_, ds_ = self._c1dot
            mx, my, mz, mf, mt, ms = self._cmax
            c1x += dt * dx_  # c1_hat only grows (r |S| >= 0), so only its upper bound can act
            if c1x > mx:
                c1x = mx
            c1y += dt * dy_
            if c1y > my:
                c1y = my
            c1z += dt * dz_
            if c1z > mz:
                c1z = mz
            c1f += dt * df_
            if c1f > mf:
                c1f = mf
            c1t += dt * dt_
            if c1t > mt:
                c1t = mt
            c1s += dt * ds_
            if c1s > ms:
                c1s = ms
            if ext:
                dx_, dy_, dz_, df_, dt_, ds_ = self._rhodot
                lp, hp, la, ha = self._rbounds
                rx += dt * dx_
                rx = lp if rx < lp else hp if rx > hp else rx
                ry += dt * dy_
                ry = lp if ry < lp else hp if ry > hp else ry
                rz += dt * dz_
                rz = lp if rz < lp else hp if rz > hp else rz
                rf_ += dt * df_
                rf_ = la if rf_ < la else ha if rf_ > ha else rf_
                rt_ += dt * dt_
                rt_ = la if rt_ < la else ha if rt_ > ha else rt_
                rs_ += dt * ds_
                rs_ = la if rs_ < la else ha if rs_ > ha else rs_

        c0x, c0y, c0z, c0f, c0t, c0s = self._c0
        iex, iey, iez, ief, iet, ies = self._ieps

        # position layer: S = c0 e + e', nu = -e - c0 e' + q_dd_d - c1_hat sw(S)   (eqs. 26, 28)
        ex = x - xd
        ey = y - yd
        ez = z - zd
        dex = vx - vxd
        dey = vy - vyd
        dez = vz - vzd
        sx = c0x * ex + dex
        sy = c0y * ey + dey
        sz = c0z * ez + dez
        if self._sign_pos:
            wx = (sx > 0.0) - (sx < 0.0)
            wy = (sy > 0.0) - (sy < 0.0)
            wz = (sz > 0.0) - (sz < 0.0)
        else:
            wx = tanh(sx * iex)
            wy = tanh(sy * iey)
            wz = tanh(sz * iez)
        m, g, tmax, ttilt, ix, iy, iz, cg1, cg2, cg3, jr1, jr2 = self._k
        v1 = -ex - c0x * dex + axd - c1x * wx + rx * vx
        v2 = -ey - c0y * dey + ayd - c1y * wy + ry * vy
        v3 = -ez - c0z * dez + azd - c1z * wz + rz * vz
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

        # attitude layer (eqs. 31, 38): u = I (nu - f), the drag part of f from rho
        ef = phi - phid
        et = th - thd
        es = psi - psid
        if not -pi <= es < pi:
            es = wrap_pi(es)
        def_ = dphi - dphid
        det = dth - dthd
        des = dpsi - dpsid
        sf_ = c0f * ef + def_
        st_ = c0t * et + det
        ss_ = c0s * es + des
        if self._sign_att:
            wf = (sf_ > 0.0) - (sf_ < 0.0)
            wt = (st_ > 0.0) - (st_ < 0.0)
            ws = (ss_ > 0.0) - (ss_ < 0.0)
        else:
            wf = tanh(sf_ * ief)
            wt = tanh(st_ * iet)
            ws = tanh(ss_ * ies)
        gf = dphi * abs(dphi)
        gt = dth * abs(dth)
        gs = dpsi * abs(dpsi)
        wr = self._wr
        u2 = ix * (-ef - c0f * def_ + ddphid - c1f * wf - cg1 * dth * dpsi + jr1 * dth * wr + rf_ * gf)
        u3 = iy * (-et - c0t * det + ddthd - c1t * wt - cg2 * dphi * dpsi - jr2 * dphi * wr + rt_ * gt)
        u4 = iz * (-es - c0s * des + ddpsid - c1s * ws - cg3 * dphi * dth + rs_ * gs)

        # rate setpoint: eta_dot_d - c0 e (the virtual rate that makes S = 0), through W(eta)
        pf = dphid - c0f * ef
        pt = dthd - c0t * et
        ps = dpsid - c0s * es
        snf = sin(phi)
        csf = cos(phi)
        snt = sin(th)
        cst = cos(th)
        p = pf - snt * ps
        q = csf * pt + snf * cst * ps
        r = csf * cst * ps - snf * pt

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

        # the adaptive laws' derivatives, applied at the next update (departure 7: frozen
        # while the vehicle cannot follow the command)
        s6 = (sx, sy, sz, sf_, st_, ss_)
        if sat:
            self._adapting = False
        else:
            self._adapting = True
            r0, r1, r2, r3, r4, r5 = self._r
            self._c1dot = (r0 * abs(sx), r1 * abs(sy), r2 * abs(sz),
                           r3 * abs(sf_), r4 * abs(st_), r5 * abs(ss_))
            if ext:
                g0, g1, g2, g3, g4, g5 = self._ngam  # -gamma: drho/dt = -gamma S w
                self._rhodot = (g0 * sx * vx, g1 * sy * vy, g2 * sz * vz,
                                g3 * sf_ * gf, g4 * st_ * gt, g5 * ss_ * gs)
        c1 = (c1x, c1y, c1z, c1f, c1t, c1s)
        if ext:
            rho = (rx, ry, rz, rf_, rt_, rs_)
            self._rho = rho
        else:
            rho = None
        cmd = new_command(u1, (u2, u3, u4), (phid, thd, psid), (p, q, r),
                          new_diagnostics(s6, c1, rho, sat, False))
        self._c1 = c1
        self._fs = (phid, dphid, thd, dthd)
        self._wr = wr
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
