"""Extended ABSMC with adaptive bias estimates (absmc-bias): a controller beside the paper's.

The paper's extended law (eqs. 32-38, controllers/absmc.py) explains everything its model
lacks by rho * w (w = q_dot for position, q_dot|q_dot| for attitude). A disturbance with a
constant part (or drag on the airspeed in a steady wind, kf (v - w_wind) / m) is an offset
that rho * w cannot represent, so rho turns into a fast disturbance absorber and swings
between its bounds. This law adds one adaptive bias b_hat per axis, derived from the same
Lyapunov argument (docs/paper.md, "A bias estimate beside the drag estimate"):

    S = c0 e + e_dot
    position  v_i = nu_i + rho_i q_dot_i - b_hat_i
    attitude  u_j = I_j (nu_j - f_j^0 + rho_j w_j - b_hat_j)
    nu = -e - c0 e_dot + q_dd_d - c1_hat sw(S)                        (as eqs. 26, 28, 31)

With d = b + d~ (b its constant part), rho~ = rho - k/m and b~ = b_hat - b,
S_dot = -e - c1_hat sw(S) + rho~ w - b~ + d~; adding b~^2 / (2 gamma_b) to V4 (eq. 37) gives

    drho/dt   = -gamma S w       (eqs. 33, 38, unchanged)
    db_hat/dt = +gamma_b S

On a trajectory whose velocity turns (the helix) a bias stays put while rho w does not, so the
two are told apart and both converge. Departure 7 applies to b_hat as to the other estimates:
projected onto [-b_max, b_max], and frozen while thrust, tilt, yaw or a rotor is saturated.
b_hat starts at zero. Everything else (thrust and angles, command filter, omega_r, the rate
setpoint, the non-finite policy) is the extended ABSMC's.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from math import cos, isfinite, sin

from numba import njit

from .absmc import (A_C0, A_CMAX, A_IEPS, A_NGAM, A_R, A_RB, A_SIGN_ATT, A_SIGN_POS, ABSMC,
                    B_ADAPT, B_C1, B_C1DOT, B_RHO, B_RHODOT, AbsmcExtGains, _sw)
from .absmc import N_MEM as N_MEM_ABSMC
from .common import ControllerStatus, new_command, new_diagnostics
from .kernel import (G_CG1, G_CG2, G_CG3, G_IX, G_IY, G_IZ, G_JR1, G_JR2, G_LAW, HELD_COMMAND,
                     HELD_INPUT, M_LAW, M_WR, O_BIAS, O_C1, O_RHO, O_SLIDING, clamp_dt,
                     command_filter, commit, hold, inputs_finite, load_inputs, rotor_shape, split,
                     thrust_and_angles, wrap_pi)


def bias_dot(gamma_b: float, s: float) -> float:
    """db_hat/dt = +gamma_b S (the control subtracts b_hat; docs/paper.md derives the sign)."""
    return gamma_b * s


@dataclass(frozen=True, slots=True)
class AbsmcBiasGains(AbsmcExtGains):
    """AbsmcExtGains plus the bias adaptation, per axis.

    gamma_b_pos_1_s2: rate of db_hat/dt = gamma_b S for position (b_hat [m/s^2], S [m/s]);
    gamma_b_att_1_s2: for attitude (b_hat [rad/s^2], S [rad/s]). bias_max_*: the projection
    bounds, b_hat in [-bias_max, bias_max]. filter_read_at: where in the control period the
    attitude layer reads the command filter (phi_d, theta_d and their derivatives), as a
    fraction of dt. The paper's laws read it at the end of the period (1.0) while the state is
    at its start and the command is then held over the period; that half-sample lead puts a
    term in phase with the rates into S, which the attitude rho learns as drag. 0.5, the middle
    of the hold, removes it (docs/paper.md, section 9).
    """

    gamma_att_s2_rad4: tuple = (20.0, 20.0, 1.0)  # absmc-ext's is (1, 1, 1): configs/controllers.toml
    gamma_b_pos_1_s2: tuple = (60.0, 60.0, 10.0)
    gamma_b_att_1_s2: tuple = (0.0, 0.0, 0.0)
    bias_max_pos_m_s2: tuple = (1.2, 1.2, 3.0)
    bias_max_att_rad_s2: tuple = (5.0, 5.0, 1.0)
    filter_read_at: float = 0.5

    def __post_init__(self):
        AbsmcExtGains.__post_init__(self)
        f = self.filter_read_at
        if not (isinstance(f, (int, float)) and isfinite(f) and 0.0 < f <= 1.0):
            raise ValueError(f"filter_read_at must be in (0, 1] (a fraction of the control "
                             f"period: 1 the end, as the paper's laws; 0.5 the middle), not {f!r}")
        for n in ("gamma_b_pos_1_s2", "gamma_b_att_1_s2", "bias_max_pos_m_s2", "bias_max_att_rad_s2"):
            v = getattr(self, n)
            if not (len(v) == 3 and all(isinstance(x, (int, float)) and isfinite(x) and x >= 0.0
                                        for x in v)):
                raise ValueError(f"{n} must be three non-negative finite numbers, not {v!r}")


# gains after absmc's block (G_LAW + 37 values): gamma_b[6], b_max[6], filter_read_at
A_GB = G_LAW + 37
A_BMAX = A_GB + 6
A_FREAD = A_BMAX + 6
# memory after absmc's (N_MEM_ABSMC values): b_hat[6], its derivative[6]
B_BIAS = M_LAW + N_MEM_ABSMC
B_BIASDOT = B_BIAS + 6
N_MEM = N_MEM_ABSMC + 12


@njit(cache=True)
def absmc_bias_law(inp, dt, g, mem, out):
    """One absmc-bias step over flat arrays (controllers.kernel; layout of controllers.absmc
    plus b_hat)."""
    if not inputs_finite(inp):
        return hold(mem, out, HELD_INPUT)
    dt = clamp_dt(dt)
    x, y, z, vx, vy, vz = inp[0], inp[1], inp[2], inp[3], inp[4], inp[5]
    phi, th, psi, dphi, dth, dpsi = inp[6], inp[7], inp[8], inp[9], inp[10], inp[11]
    xd, yd, zd, vxd, vyd, vzd = inp[12], inp[13], inp[14], inp[15], inp[16], inp[17]
    axd, ayd, azd, psid, dpsid, ddpsid = inp[18], inp[19], inp[20], inp[21], inp[22], inp[23]

    # advance the estimates over the last interval (forward Euler), then project
    c1 = out[O_C1:O_C1 + 6]  # (out as scratch: a hold overwrites it whole)
    rho = out[O_RHO:O_RHO + 6]
    b = out[O_BIAS:O_BIAS + 6]
    for i in range(6):
        c1[i] = mem[B_C1 + i]
        rho[i] = mem[B_RHO + i]
        b[i] = mem[B_BIAS + i]
    if mem[B_ADAPT] != 0.0:
        for i in range(6):
            c = c1[i] + dt * mem[B_C1DOT + i]
            mx = g[A_CMAX + i]
            c1[i] = mx if c > mx else c
            lo = g[A_RB] if i < 3 else g[A_RB + 2]
            hi = g[A_RB + 1] if i < 3 else g[A_RB + 3]
            v = rho[i] + dt * mem[B_RHODOT + i]
            rho[i] = lo if v < lo else hi if v > hi else v
            bm = g[A_BMAX + i]
            v = b[i] + dt * mem[B_BIASDOT + i]
            b[i] = -bm if v < -bm else bm if v > bm else v
    c0x, c0y, c0z, c0f, c0t, c0s = (g[A_C0], g[A_C0 + 1], g[A_C0 + 2], g[A_C0 + 3], g[A_C0 + 4],
                                    g[A_C0 + 5])
    sign_pos = g[A_SIGN_POS] != 0.0
    sign_att = g[A_SIGN_ATT] != 0.0

    # position layer: v = nu + rho q_dot - b_hat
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
    v1 = -ex - c0x * dex + axd - c1[0] * wx + rho[0] * vx - b[0]
    v2 = -ey - c0y * dey + ayd - c1[1] * wy + rho[1] * vy - b[1]
    v3 = -ez - c0z * dez + azd - c1[2] * wz + rho[2] * vz - b[2]
    u1, phi_r, th_r, sat = thrust_and_angles(v1, v2, v3, psid, g)
    # the filter's state at the end of the period is stored; the law reads it at filter_read_at
    phin, dphin, ddphid, thn, dthn, ddthd = command_filter(mem, phi_r, th_r, dt, g)
    phid, dphid, thd, dthd = phin, dphin, thn, dthn
    if g[A_FREAD] != 1.0:
        phid, dphid, ddphid, thd, dthd, ddthd = command_filter(mem, phi_r, th_r, g[A_FREAD] * dt, g)

    # attitude layer: u = I (nu - f^0 + rho w - b_hat)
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
    u2 = g[G_IX] * (-ef - c0f * def_ + ddphid - c1[3] * wf - g[G_CG1] * dth * dpsi
                    + g[G_JR1] * dth * wr + rho[3] * gf - b[3])
    u3 = g[G_IY] * (-et - c0t * det + ddthd - c1[4] * wt - g[G_CG2] * dphi * dpsi
                    - g[G_JR2] * dphi * wr + rho[4] * gt - b[4])
    u4 = g[G_IZ] * (-es - c0s * des + ddpsid - c1[5] * ws - g[G_CG3] * dphi * dth
                    + rho[5] * gs - b[5])

    # rate setpoint: eta_dot_d - c0 e, through W(eta)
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
        return hold(mem, out, HELD_COMMAND)
    u4, wr, sat = rotor_shape(u1, u2, u3, u4, g, sat)
    if not math.isfinite(u4 + wr):
        return hold(mem, out, HELD_COMMAND)

    # the adaptive laws' derivatives, applied at the next update (frozen while saturated)
    s6 = (sx, sy, sz, sf_, st_, ss_)
    reg = (vx, vy, vz, gf, gt, gs)
    if sat:
        mem[B_ADAPT] = 0.0
    else:
        mem[B_ADAPT] = 1.0
        for i in range(6):
            mem[B_C1DOT + i] = g[A_R + i] * abs(s6[i])
            mem[B_RHODOT + i] = g[A_NGAM + i] * s6[i] * reg[i]
            mem[B_BIASDOT + i] = g[A_GB + i] * s6[i]
    for i in range(6):
        out[O_SLIDING + i] = s6[i]
        mem[B_C1 + i] = c1[i]
        mem[B_RHO + i] = rho[i]
        mem[B_BIAS + i] = b[i]
    return commit(mem, out, u1, u2, u3, u4, phin, dphin, thn, dthn, psid, p, q, r, wr, sat, dt)


@njit(cache=True)
def absmc_bias_call(pos, vel, euler, euler_rate, pos_d, vel_d, acc_d, yaw_d, yaw_rate_d,
                    yaw_acc_d, dt, buf, n_g, n_mem):
    """absmc_bias_law from Python (as controllers.absmc.absmc_call), with the bias estimates
    as a fourth 6-tuple."""
    g, mem, scr, out = split(buf, n_g, n_mem)
    load_inputs(scr, pos, vel, euler, euler_rate, pos_d, vel_d, acc_d, yaw_d, yaw_rate_d, yaw_acc_d)
    code = absmc_bias_law(scr, dt, g, mem, out)
    return (code, out[0], (out[1], out[2], out[3]), (out[4], out[5], out[6]),
            (out[7], out[8], out[9]), out[10] != 0.0,
            (out[11], out[12], out[13], out[14], out[15], out[16]),
            (out[17], out[18], out[19], out[20], out[21], out[22]),
            (out[23], out[24], out[25], out[26], out[27], out[28]),
            (out[29], out[30], out[31], out[32], out[33], out[34]))


class ABSMCBias(ABSMC):
    """Extended ABSMC with an adaptive bias per axis (module docstring)."""

    name = "absmc-bias"
    _gains_cls = AbsmcBiasGains
    _extended = True
    _call = staticmethod(absmc_bias_call)
    _law_mem = N_MEM

    def _law_gains(self, g: AbsmcBiasGains) -> list:
        return (ABSMC._law_gains(self, g) + [*g.gamma_b_pos_1_s2, *g.gamma_b_att_1_s2]
                + [*g.bias_max_pos_m_s2, *g.bias_max_att_rad_s2, float(g.filter_read_at)])

    def set_gains(self, gains: AbsmcBiasGains) -> None:
        """Swap gains; the estimates are kept, projected onto the new bounds."""
        had = hasattr(self, "gains")
        ABSMC.set_gains(self, gains)
        if had:
            m, g = self._mem, self._g
            for i in range(6):
                m[B_BIAS + i] = max(-g[A_BMAX + i], min(m[B_BIAS + i], g[A_BMAX + i]))

    def _reset_law(self) -> None:
        ABSMC._reset_law(self)
        self._mem[B_BIAS:B_BIAS + 12] = 0.0

    def _command(self, res):
        return new_command(res[1], res[2], res[3], res[4],
                           new_diagnostics(res[6], res[7], res[8], res[5], False, res[9]))

    @property
    def bias(self) -> tuple:
        """The bias estimates b_hat [m/s^2 x3, rad/s^2 x3]."""
        return tuple(self._mem[B_BIAS:B_BIAS + 6].tolist())

    @property
    def status(self) -> ControllerStatus:
        st = ABSMC.status.fget(self)
        adapting = self._mem[B_ADAPT] != 0.0
        bdot = tuple(self._mem[B_BIASDOT:B_BIASDOT + 6].tolist()) if adapting else (0.0,) * 6
        return dataclasses.replace(st, bias=self.bias, bias_dot=bdot)
