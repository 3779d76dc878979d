"""Adaptive backstepping sliding-mode control: ABSMC (paper eqs. 26-31) and the extended ABSMC
with online drag estimates (eqs. 32-38, Assumption 2), with docs/paper.md departures 5-7.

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

import math
from dataclasses import dataclass
from math import cos, isfinite, sin, tanh

from numba import njit

from .common import SWITCHES, ControllerStatus, new_command, new_diagnostics
from .kernel import (G_CG1, G_CG2, G_CG3, G_IX, G_IY, G_IZ, G_JR1, G_JR2, G_KAI, G_KFM, G_LAW,
                     HELD_COMMAND, HELD_INPUT, M_LAW, M_WR, O_C1, O_RHO, O_SLIDING,
                     clamp_dt, command_filter, commit, hold, inputs_finite, load_inputs,
                     rotor_shape, split, thrust_and_angles, wrap_pi)
from .wrapper import ControllerBase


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


# gains after the model block: c0[6], 1/eps[6], r[6], c1_max[6], sign_att, sign_pos, extended,
# -gamma[6], rho bounds (pos lo, pos hi, att lo, att hi)
A_C0, A_IEPS, A_R, A_CMAX = G_LAW, G_LAW + 6, G_LAW + 12, G_LAW + 18
A_SIGN_ATT, A_SIGN_POS, A_EXT, A_NGAM, A_RB = G_LAW + 24, G_LAW + 25, G_LAW + 26, G_LAW + 27, G_LAW + 33
# memory after the common block: c1_hat[6], its derivative[6], rho[6], its derivative[6], adapting
B_C1, B_C1DOT, B_RHO, B_RHODOT, B_ADAPT = M_LAW, M_LAW + 6, M_LAW + 12, M_LAW + 18, M_LAW + 24
N_MEM = 25


@njit(cache=True)
def _sw(s, ieps, sign):
    if sign:
        return 1.0 if s > 0.0 else -1.0 if s < 0.0 else 0.0
    return tanh(s * ieps)


@njit(cache=True)
def absmc_law(inp, dt, g, mem, out):
    """One ABSMC / extended ABSMC step over flat arrays (controllers.kernel): eqs. 26-38."""
    if not inputs_finite(inp):
        return hold(mem, out, HELD_INPUT)
    dt = clamp_dt(dt)
    x, y, z, vx, vy, vz = inp[0], inp[1], inp[2], inp[3], inp[4], inp[5]
    phi, th, psi, dphi, dth, dpsi = inp[6], inp[7], inp[8], inp[9], inp[10], inp[11]
    xd, yd, zd, vxd, vyd, vzd = inp[12], inp[13], inp[14], inp[15], inp[16], inp[17]
    axd, ayd, azd, psid, dpsid, ddpsid = inp[18], inp[19], inp[20], inp[21], inp[22], inp[23]
    ext = g[A_EXT] != 0.0

    # advance the estimates over the last interval (forward Euler), then project
    c1 = out[O_C1:O_C1 + 6]  # (out as scratch: a hold overwrites it whole)
    rho = out[O_RHO:O_RHO + 6]
    for i in range(6):
        c1[i] = mem[B_C1 + i]
        rho[i] = mem[B_RHO + i]
    if mem[B_ADAPT] != 0.0:
        for i in range(6):  # c1_hat only grows (r |S| >= 0), so only its upper bound can act
            c = c1[i] + dt * mem[B_C1DOT + i]
            mx = g[A_CMAX + i]
            c1[i] = mx if c > mx else c
        if ext:
            for i in range(6):
                lo = g[A_RB] if i < 3 else g[A_RB + 2]
                hi = g[A_RB + 1] if i < 3 else g[A_RB + 3]
                v = rho[i] + dt * mem[B_RHODOT + i]
                rho[i] = lo if v < lo else hi if v > hi else v
    c1x, c1y, c1z, c1f, c1t, c1s = c1[0], c1[1], c1[2], c1[3], c1[4], c1[5]
    rx, ry, rz, rf_, rt_, rs_ = rho[0], rho[1], rho[2], rho[3], rho[4], rho[5]
    c0x, c0y, c0z, c0f, c0t, c0s = (g[A_C0], g[A_C0 + 1], g[A_C0 + 2], g[A_C0 + 3], g[A_C0 + 4],
                                    g[A_C0 + 5])
    sign_pos = g[A_SIGN_POS] != 0.0
    sign_att = g[A_SIGN_ATT] != 0.0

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
    wx = _sw(sx, g[A_IEPS], sign_pos)
    wy = _sw(sy, g[A_IEPS + 1], sign_pos)
    wz = _sw(sz, g[A_IEPS + 2], sign_pos)
    v1 = -ex - c0x * dex + axd - c1x * wx + rx * vx
    v2 = -ey - c0y * dey + ayd - c1y * wy + ry * vy
    v3 = -ez - c0z * dez + azd - c1z * wz + rz * vz
    u1, phi_r, th_r, sat = thrust_and_angles(v1, v2, v3, psid, g)
    phid, dphid, ddphid, thd, dthd, ddthd = command_filter(mem, phi_r, th_r, dt, g)

    # attitude layer (eqs. 31, 38): u = I (nu - f), the drag part of f from rho
    ef = phi - phid
    et = th - thd
    es = wrap_pi(psi - psid)
    def_ = dphi - dphid
    det = dth - dthd
    des = dpsi - dpsid
    sf_ = c0f * ef + def_
    st_ = c0t * et + det
    ss_ = c0s * es + des
    wf = _sw(sf_, g[A_IEPS + 3], sign_att)
    wt = _sw(st_, g[A_IEPS + 4], sign_att)
    ws = _sw(ss_, g[A_IEPS + 5], sign_att)
    gf = dphi * abs(dphi)
    gt = dth * abs(dth)
    gs = dpsi * abs(dpsi)
    wr = mem[M_WR]
    u2 = g[G_IX] * (-ef - c0f * def_ + ddphid - c1f * wf - g[G_CG1] * dth * dpsi
                    + g[G_JR1] * dth * wr + rf_ * gf)
    u3 = g[G_IY] * (-et - c0t * det + ddthd - c1t * wt - g[G_CG2] * dphi * dpsi
                    - g[G_JR2] * dphi * wr + rt_ * gt)
    u4 = g[G_IZ] * (-es - c0s * des + ddpsid - c1s * ws - g[G_CG3] * dphi * dth + rs_ * gs)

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

    if not math.isfinite(u1 + u2 + u3 + u4 + p + q + r + phid + thd):
        return hold(mem, out, HELD_COMMAND)  # finite but absurd inputs overflowed
    u4, wr, sat = rotor_shape(u1, u2, u3, u4, g, sat)
    if not math.isfinite(u4 + wr):  # absurd moments overflowed in the rotor model
        return hold(mem, out, HELD_COMMAND)

    # the adaptive laws' derivatives, applied at the next update (departure 7: frozen
    # while the vehicle cannot follow the command)
    s6 = (sx, sy, sz, sf_, st_, ss_)
    reg = (vx, vy, vz, gf, gt, gs)
    if sat:
        mem[B_ADAPT] = 0.0
    else:
        mem[B_ADAPT] = 1.0
        for i in range(6):
            mem[B_C1DOT + i] = g[A_R + i] * abs(s6[i])
            if ext:  # -gamma: drho/dt = -gamma S w
                mem[B_RHODOT + i] = g[A_NGAM + i] * s6[i] * reg[i]
    for i in range(6):
        out[O_SLIDING + i] = s6[i]
        mem[B_C1 + i] = c1[i]
        if ext:
            mem[B_RHO + i] = rho[i]
        else:
            rho[i] = math.nan
    return commit(mem, out, u1, u2, u3, u4, phid, dphid, thd, dthd, psid, p, q, r, wr, sat, dt)


@njit(cache=True)
def absmc_call(pos, vel, euler, euler_rate, pos_d, vel_d, acc_d, yaw_d, yaw_rate_d, yaw_acc_d, dt,
               buf, n_g, n_mem):
    """absmc_law from Python (as controllers.bsc.bsc_call), with the sliding surfaces and
    estimates as three more 6-tuples."""
    g, mem, scr, out = split(buf, n_g, n_mem)
    load_inputs(scr, pos, vel, euler, euler_rate, pos_d, vel_d, acc_d, yaw_d, yaw_rate_d, yaw_acc_d)
    code = absmc_law(scr, dt, g, mem, out)
    return (code, out[0], (out[1], out[2], out[3]), (out[4], out[5], out[6]),
            (out[7], out[8], out[9]), out[10] != 0.0,
            (out[11], out[12], out[13], out[14], out[15], out[16]),
            (out[17], out[18], out[19], out[20], out[21], out[22]),
            (out[23], out[24], out[25], out[26], out[27], out[28]))


class ABSMC(ControllerBase):
    """Adaptive backstepping sliding-mode controller (eqs. 26-31), drag known."""

    name = "absmc"
    _gains_cls = AbsmcGains
    _extended = False
    _call = staticmethod(absmc_call)
    _law_mem = N_MEM

    def _law_gains(self, g: AbsmcGains) -> list:
        sign_att = g.switch == "sign"
        out = [*g.c0_pos_1_s, *g.c0_att_1_s, *(1.0 / e for e in g.eps_pos_m_s + g.eps_att_rad_s),
               *g.r_pos_1_s2, *g.r_att_1_s2, *g.c1_max_pos_m_s2, *g.c1_max_att_rad_s2,
               float(sign_att), float(sign_att and g.sign_in_position), float(self._extended)]
        if self._extended:
            out += [-v for v in g.gamma_pos_1_m2 + g.gamma_att_s2_rad4]
            out += [g.rho_min_pos_1_s, g.rho_max_pos_1_s, g.rho_min_att_1_rad, g.rho_max_att_1_rad]
        else:
            out += [0.0] * 10
        return out

    def set_gains(self, gains: AbsmcGains) -> None:
        """Swap gains (PX4 style setter). Estimates are kept, projected onto the new bounds.
        The command filter's frequency is fixed at construction."""
        had = hasattr(self, "gains")
        super().set_gains(gains)
        if had:  # a swap, not the construction: project what we have
            m, g = self._mem, self._g
            for i in range(6):
                m[B_C1 + i] = min(m[B_C1 + i], g[A_CMAX + i])
                if self._extended:
                    lo, hi = (g[A_RB], g[A_RB + 1]) if i < 3 else (g[A_RB + 2], g[A_RB + 3])
                    m[B_RHO + i] = max(lo, min(m[B_RHO + i], hi))

    def _initial_rho(self) -> tuple:
        raw = self.model.drag_over_mass() + self.model.drag_over_inertia()
        if not self._extended:
            return raw
        g = self.gains
        lp, hp, la, ha = g.rho_min_pos_1_s, g.rho_max_pos_1_s, g.rho_min_att_1_rad, g.rho_max_att_1_rad
        return tuple(max(lo, min(v, hi)) for v, lo, hi in zip(raw, (lp,) * 3 + (la,) * 3, (hp,) * 3 + (ha,) * 3))

    def _reset_law(self) -> None:
        g = self.gains
        m = self._mem
        m[B_C1:B_C1 + 6] = g.c1_init_pos_m_s2 + g.c1_init_att_rad_s2
        m[B_C1DOT:B_C1DOT + 6] = 0.0
        m[B_RHO:B_RHO + 6] = self._initial_rho()
        m[B_RHODOT:B_RHODOT + 6] = 0.0
        m[B_ADAPT] = 0.0

    def _command(self, res):
        return new_command(res[1], res[2], res[3], res[4],
                           new_diagnostics(res[6], res[7], res[8] if self._extended else None, res[5], False))

    @property
    def c1_hat(self) -> tuple:
        return tuple(self._mem[B_C1:B_C1 + 6].tolist())

    @property
    def rho(self) -> tuple:
        """Drag coefficients in use: estimates (extended) or the model's (plain ABSMC)."""
        return tuple(self._mem[B_RHO:B_RHO + 6].tolist())

    @property
    def status(self) -> ControllerStatus:
        z6 = (0.0,) * 6
        m = self._mem
        adapting = m[B_ADAPT] != 0.0
        c1dot = tuple(m[B_C1DOT:B_C1DOT + 6].tolist())
        rhodot = tuple(m[B_RHODOT:B_RHODOT + 6].tolist())
        return ControllerStatus(**self._status_common(), c1_hat=self.c1_hat,
                                c1_hat_dot=c1dot if adapting else z6,
                                rho=self.rho if self._extended else None,
                                rho_dot=(rhodot if adapting else z6) if self._extended else None)


class ABSMCExt(ABSMC):
    """Extended ABSMC (eqs. 32-38): ABSMC with the drag coefficients estimated online."""

    name = "absmc-ext"
    _gains_cls = AbsmcExtGains
    _extended = True
