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
(`controllers.kernel`). The rate setpoint is eta_dot_d - c0 e (the rate that puts the
attitude on S = 0) through W(eta). With tanh, S never reaches zero, so c1_hat (eq. 27)
grows for ever and its bound c1_max decides the boundary-layer gain c1_hat / eps in the end.

One compiled law, `absmc_law`, flies the family: ABSMC, the extended ABSMC and absmc-bias
(controllers/absmc_bias.py: the bias estimate b_hat subtracted in both layers) are its options
(GAINS: extended, bias, the switch per layer, filter_read_at), chosen by each class's gains.
The paper's equations appear once, in the kernel's pieces (`sliding_axis`: eqs. 26, 28, 31;
`attitude_moments`: eqs. 31, 38) and in the two hooks here: `advance_estimates` (the estimates
moved on and projected) and `estimate_derivatives` (eq. 27's gain derivative, eqs. 33 and 38's
drag derivatives, the bias derivative).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from math import isfinite

from numba import njit

from .common import SWITCHES, ControllerStatus, new_command, new_diagnostics
from .kernel import (G_LAW, HELD_COMMAND, HELD_INPUT, I_ACCD, I_ERATE, I_VEL, I_YAWAD, I_YAWD,
                     M_LAW, M_WR, O_BIAS, O_C1, O_RHO, O_SLIDING, attitude_errors,
                     attitude_moments, clamp_dt, command_filter, command_tuple, commit, hold,
                     inputs_finite, load_inputs, position_errors, rate_setpoint, rotor_shape,
                     sliding_axis, split, thrust_and_angles)
from .layout import Layout
from .wrapper import ControllerBase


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


# The family's gains after the model block. Options: extended (adapt rho, eqs. 33, 38),
# bias (adapt b_hat, controllers.absmc_bias), sign_att / sign_pos (the switch per layer), and
# filter_read_at (where in the period the attitude layer reads the command filter).
GAINS = Layout("g absmc", (
    ("c0", 6), ("ieps", 6), ("r", 6), ("c1_max", 6), ("sign_att", 1), ("sign_pos", 1),
    ("extended", 1), ("neg_gamma", 6), ("rho_bounds", 4), ("bias", 1), ("gamma_b", 6),
    ("b_max", 6), ("filter_read_at", 1)), start=G_LAW)
A_C0, A_IEPS, A_R, A_CMAX = GAINS["c0"], GAINS["ieps"], GAINS["r"], GAINS["c1_max"]
A_SIGN_ATT, A_SIGN_POS, A_EXT = GAINS["sign_att"], GAINS["sign_pos"], GAINS["extended"]
A_NGAM, A_RB, A_BIAS = GAINS["neg_gamma"], GAINS["rho_bounds"], GAINS["bias"]
A_GB, A_BMAX, A_FREAD = GAINS["gamma_b"], GAINS["b_max"], GAINS["filter_read_at"]
A_END = GAINS.end  # a law built on this one (absmc-robust) puts its own gains from here
# memory after the common block: the estimates and the derivatives left for the next update
MEMORY = Layout("mem absmc", (
    ("c1", 6), ("c1_dot", 6), ("rho", 6), ("rho_dot", 6), ("adapt", 1), ("bias", 6),
    ("bias_dot", 6)), start=M_LAW)
B_C1, B_C1DOT, B_RHO, B_RHODOT = MEMORY["c1"], MEMORY["c1_dot"], MEMORY["rho"], MEMORY["rho_dot"]
B_ADAPT, B_BIAS, B_BIASDOT = MEMORY["adapt"], MEMORY["bias"], MEMORY["bias_dot"]
N_MEM = MEMORY.size


@njit(cache=True, inline="always")
def advance_estimates(g, mem, dt, out, ext, bias):
    """Hook: the estimates over the last interval (forward Euler with the derivatives the
    previous update left), each projected onto its bounds (departure 7), in out's c1, rho and
    bias blocks (scratch until the command is committed). c1_hat only grows (r |S| >= 0), so
    only its upper bound can act."""
    for i in range(6):
        c = out[O_C1 + i] + dt * mem[B_C1DOT + i]
        mx = g[A_CMAX + i]
        out[O_C1 + i] = mx if c > mx else c
    if ext:
        for i in range(6):
            lo = g[A_RB] if i < 3 else g[A_RB + 2]
            hi = g[A_RB + 1] if i < 3 else g[A_RB + 3]
            v = out[O_RHO + i] + dt * mem[B_RHODOT + i]
            out[O_RHO + i] = lo if v < lo else hi if v > hi else v
    if bias:
        for i in range(6):
            bm = g[A_BMAX + i]
            v = out[O_BIAS + i] + dt * mem[B_BIASDOT + i]
            out[O_BIAS + i] = -bm if v < -bm else bm if v > bm else v


@njit(cache=True, inline="always")
def estimate_derivatives(g, mem, s6, reg, ext, bias):
    """Hook: the adaptive laws' derivatives, applied at the next update. Eq. 27's gain
    derivative dc1_hat/dt = r |S|; eqs. 33, 38: drho/dt = -gamma S w (g holds -gamma);
    the bias: db_hat/dt = gamma_b S (controllers.absmc_bias)."""
    for i in range(6):
        mem[B_C1DOT + i] = g[A_R + i] * abs(s6[i])
    if ext:
        for i in range(6):
            mem[B_RHODOT + i] = g[A_NGAM + i] * s6[i] * reg[i]
    if bias:
        for i in range(6):
            mem[B_BIASDOT + i] = g[A_GB + i] * s6[i]


@njit(cache=True)
def absmc_law(inp, dt, g, mem, out):
    """One step of the adaptive family over flat arrays (controllers.kernel): ABSMC, the
    extended ABSMC and absmc-bias by their options in g (GAINS). Eqs. 26-38."""
    # the bias option as a constant in each copy of the step: without it the compiler drops
    # the bias terms altogether (x - 0.0 is x), so absmc and absmc-ext pay nothing for it
    if g[A_BIAS] != 0.0:
        return family_step(inp, dt, g, mem, out, True)
    return family_step(inp, dt, g, mem, out, False)


@njit(cache=True, inline="always")
def family_step(inp, dt, g, mem, out, bias):
    """absmc_law's step, `bias` a constant (see there)."""
    if not inputs_finite(inp):
        return hold(mem, out, HELD_INPUT)
    dt = clamp_dt(dt)
    ext = g[A_EXT] != 0.0
    # the estimates, in out's diagnostics blocks as scratch (a hold overwrites out whole)
    for i in range(6):
        out[O_C1 + i] = mem[B_C1 + i]
        out[O_RHO + i] = mem[B_RHO + i]
    if bias:
        for i in range(6):
            out[O_BIAS + i] = mem[B_BIAS + i]
    if mem[B_ADAPT] != 0.0:
        advance_estimates(g, mem, dt, out, ext, bias)
    c1 = (out[O_C1], out[O_C1 + 1], out[O_C1 + 2], out[O_C1 + 3], out[O_C1 + 4], out[O_C1 + 5])
    rho = (out[O_RHO], out[O_RHO + 1], out[O_RHO + 2], out[O_RHO + 3], out[O_RHO + 4],
           out[O_RHO + 5])
    # the bias estimates in use: none without the option (subtracting 0.0 changes no bit)
    b0, b1, b2, b3, b4, b5 = ((out[O_BIAS], out[O_BIAS + 1], out[O_BIAS + 2], out[O_BIAS + 3],
                               out[O_BIAS + 4], out[O_BIAS + 5]) if bias else (0.0,) * 6)

    # position layer, eqs. 26, 28, 32: v = nu + rho q_dot - b_hat
    ex, ey, ez, dex, dey, dez = position_errors(inp)
    vx, vy, vz = inp[I_VEL], inp[I_VEL + 1], inp[I_VEL + 2]
    sign = g[A_SIGN_POS] != 0.0
    sx, nx = sliding_axis(ex, dex, inp[I_ACCD], g[A_C0], c1[0], g[A_IEPS], sign)
    sy, ny = sliding_axis(ey, dey, inp[I_ACCD + 1], g[A_C0 + 1], c1[1], g[A_IEPS + 1], sign)
    sz, nz = sliding_axis(ez, dez, inp[I_ACCD + 2], g[A_C0 + 2], c1[2], g[A_IEPS + 2], sign)
    psid = inp[I_YAWD]
    u1, phi_r, th_r, sat = thrust_and_angles(nx + rho[0] * vx - b0, ny + rho[1] * vy - b1,
                                             nz + rho[2] * vz - b2, psid, g)
    # the filter's state at the end of the period is stored; the law reads it at filter_read_at
    # (a field of absmc-bias's gains: 1, the end, for the others)
    phin, dphin, ddphid, thn, dthn, ddthd = command_filter(mem, phi_r, th_r, dt, g)
    phid, dphid, thd, dthd = phin, dphin, thn, dthn
    if bias and g[A_FREAD] != 1.0:
        phid, dphid, ddphid, thd, dthd, ddthd = command_filter(mem, phi_r, th_r, g[A_FREAD] * dt, g)

    # attitude layer, eqs. 31, 38: u = I (nu - f^0 + rho w - b_hat), w = q_dot |q_dot|
    ef, et, es, def_, det, des = attitude_errors(inp, phid, dphid, thd, dthd)
    sign = g[A_SIGN_ATT] != 0.0
    sf_, nf = sliding_axis(ef, def_, ddphid, g[A_C0 + 3], c1[3], g[A_IEPS + 3], sign)
    st_, nt = sliding_axis(et, det, ddthd, g[A_C0 + 4], c1[4], g[A_IEPS + 4], sign)
    ss_, ns = sliding_axis(es, des, inp[I_YAWAD], g[A_C0 + 5], c1[5], g[A_IEPS + 5], sign)
    dphi, dth, dpsi = inp[I_ERATE], inp[I_ERATE + 1], inp[I_ERATE + 2]
    gf = dphi * abs(dphi)
    gt = dth * abs(dth)
    gs = dpsi * abs(dpsi)
    u2, u3, u4 = attitude_moments(g, nf, nt, ns, dphi, dth, dpsi, mem[M_WR], rho[3] * gf,
                                  rho[4] * gt, rho[5] * gs, b3, b4, b5)
    p, q, r = rate_setpoint(inp, ef, et, es, dphid, dthd, g[A_C0 + 3], g[A_C0 + 4], g[A_C0 + 5])

    if not math.isfinite(u1 + u2 + u3 + u4 + p + q + r + phid + thd):
        return hold(mem, out, HELD_COMMAND)  # finite but absurd inputs overflowed
    u4, wr, sat = rotor_shape(u1, u2, u3, u4, g, sat)
    if not math.isfinite(u4 + wr):  # absurd moments overflowed in the rotor model
        return hold(mem, out, HELD_COMMAND)

    # departure 7: adaptation frozen while the vehicle cannot follow the command
    s6 = (sx, sy, sz, sf_, st_, ss_)
    if sat:
        mem[B_ADAPT] = 0.0
    else:
        mem[B_ADAPT] = 1.0
        estimate_derivatives(g, mem, s6, (vx, vy, vz, gf, gt, gs), ext, bias)
    for i in range(6):
        out[O_SLIDING + i] = s6[i]
        mem[B_C1 + i] = out[O_C1 + i]
    if ext:
        for i in range(6):
            mem[B_RHO + i] = out[O_RHO + i]
    else:
        for i in range(6):
            out[O_RHO + i] = math.nan  # (the model's drag, not an estimate: not reported)
    if bias:
        for i in range(6):
            mem[B_BIAS + i] = out[O_BIAS + i]
    else:
        for i in range(6):
            out[O_BIAS + i] = math.nan
    return commit(mem, out, u1, u2, u3, u4, phin, dphin, thn, dthn, psid, p, q, r, wr, sat, dt)


@njit(cache=True)
def absmc_call(pos, vel, euler, euler_rate, pos_d, vel_d, acc_d, yaw_d, yaw_rate_d, yaw_acc_d, dt,
               buf, n_g, n_mem):
    """absmc_law from Python (as controllers.bsc.bsc_call)."""
    g, mem, scr, out = split(buf, n_g, n_mem)
    load_inputs(scr, pos, vel, euler, euler_rate, pos_d, vel_d, acc_d, yaw_d, yaw_rate_d, yaw_acc_d)
    return command_tuple(absmc_law(scr, dt, g, mem, out), out)


class ABSMC(ControllerBase):
    """Adaptive backstepping sliding-mode controller (eqs. 26-31), drag known."""

    name = "absmc"
    _gains_cls = AbsmcGains
    _extended = False  # adapt rho (eqs. 33, 38)
    _bias = False  # adapt b_hat (controllers.absmc_bias)
    _law = staticmethod(absmc_law)  # the compiled law the offline engine flies
    _call = staticmethod(absmc_call)
    _law_mem = N_MEM

    def _law_gains(self, g: AbsmcGains) -> list:
        sign_att = g.switch == "sign"
        ext = {}
        if self._extended:
            ext = dict(neg_gamma=[-v for v in g.gamma_pos_1_m2 + g.gamma_att_s2_rad4],
                       rho_bounds=(g.rho_min_pos_1_s, g.rho_max_pos_1_s, g.rho_min_att_1_rad,
                                   g.rho_max_att_1_rad))
        if self._bias:
            ext.update(bias=1.0, gamma_b=g.gamma_b_pos_1_s2 + g.gamma_b_att_1_s2,
                       b_max=g.bias_max_pos_m_s2 + g.bias_max_att_rad_s2,
                       filter_read_at=g.filter_read_at)
        return GAINS.zeros(
            c0=g.c0_pos_1_s + g.c0_att_1_s, ieps=[1.0 / e for e in g.eps_pos_m_s + g.eps_att_rad_s],
            r=g.r_pos_1_s2 + g.r_att_1_s2, c1_max=g.c1_max_pos_m_s2 + g.c1_max_att_rad_s2,
            sign_att=float(sign_att), sign_pos=float(sign_att and g.sign_in_position),
            extended=float(self._extended), filter_read_at=ext.pop("filter_read_at", 1.0), **ext)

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
                if self._bias:
                    m[B_BIAS + i] = max(-g[A_BMAX + i], min(m[B_BIAS + i], g[A_BMAX + i]))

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
        m[B_BIAS:B_BIAS + 6] = 0.0
        m[B_BIASDOT:B_BIASDOT + 6] = 0.0

    def _command(self, res):
        return new_command(res[1], res[2], res[3], res[4],
                           new_diagnostics(res[6], res[7], res[8] if self._extended else None, res[5],
                                           False, res[9] if self._bias else None))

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
        bias = bdot = None
        if self._bias:
            bias = tuple(m[B_BIAS:B_BIAS + 6].tolist())
            bdot = tuple(m[B_BIASDOT:B_BIASDOT + 6].tolist()) if adapting else z6
        return ControllerStatus(**self._status_common(), c1_hat=self.c1_hat,
                                c1_hat_dot=c1dot if adapting else z6,
                                rho=self.rho if self._extended else None,
                                rho_dot=(rhodot if adapting else z6) if self._extended else None,
                                bias=bias, bias_dot=bdot)


class ABSMCExt(ABSMC):
    """Extended ABSMC (eqs. 32-38): ABSMC with the drag coefficients estimated online."""

    name = "absmc-ext"
    _gains_cls = AbsmcExtGains
    _extended = True
