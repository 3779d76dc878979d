"""Backstepping controller (BSC): the paper's Lemma 1 applied per axis, eqs. 19 and 23, with
docs/paper.md departure 5 (eq. 19's form of the law, exact cancellation of the model's drift).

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

import math
from dataclasses import dataclass
from math import cos, isfinite, sin

from numba import njit

from .kernel import (G_CG1, G_CG2, G_CG3, G_IX, G_IY, G_IZ, G_JR1, G_JR2, G_KAI, G_KFM, G_LAW,
                     HELD_COMMAND, HELD_INPUT, M_WR, NOUT, O_SLIDING, clamp_dt, command_filter,
                     commit, hold, inputs_finite, load_inputs, rotor_shape, split,
                     thrust_and_angles, wrap_pi)
from .params import ModelParams
from .wrapper import ControllerBase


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


@njit(cache=True)
def bsc_law(inp, dt, g, mem, out):
    """One BSC step over flat arrays (controllers.kernel): eqs. 10, 19, 20, 23."""
    if not inputs_finite(inp):
        return hold(mem, out, HELD_INPUT)
    dt = clamp_dt(dt)
    x, y, z, vx, vy, vz = inp[0], inp[1], inp[2], inp[3], inp[4], inp[5]
    phi, th, psi, dphi, dth, dpsi = inp[6], inp[7], inp[8], inp[9], inp[10], inp[11]
    xd, yd, zd, vxd, vyd, vzd = inp[12], inp[13], inp[14], inp[15], inp[16], inp[17]
    axd, ayd, azd, psid, dpsid, ddpsid = inp[18], inp[19], inp[20], inp[21], inp[22], inp[23]
    k = G_LAW
    a0x, a0y, a0z, a1x, a1y, a1z = g[k], g[k + 1], g[k + 2], g[k + 3], g[k + 4], g[k + 5]
    a0f, a0t, a0s, a1f, a1t, a1s = g[k + 6], g[k + 7], g[k + 8], g[k + 9], g[k + 10], g[k + 11]
    kfx, kfy, kfz = g[G_KFM], g[G_KFM + 1], g[G_KFM + 2]
    kax, kay, kaz = g[G_KAI], g[G_KAI + 1], g[G_KAI + 2]

    # position layer, eq. 19: nu = -e - a0 e' + q_dd_d - a1 (e' + a0 e); v = nu + (kf/m) q'
    ex = x - xd
    ey = y - yd
    ez = z - zd
    dex = vx - vxd
    dey = vy - vyd
    dez = vz - vzd
    v1 = -ex - a0x * dex + axd - a1x * (dex + a0x * ex) + kfx * vx
    v2 = -ey - a0y * dey + ayd - a1y * (dey + a0y * ey) + kfy * vy
    v3 = -ez - a0z * dez + azd - a1z * (dez + a0z * ez) + kfz * vz
    u1, phi_r, th_r, sat = thrust_and_angles(v1, v2, v3, psid, g)
    phid, dphid, ddphid, thd, dthd, ddthd = command_filter(mem, phi_r, th_r, dt, g)

    # attitude layer, eq. 23 with departure 5: u = I (nu - f)
    wr = mem[M_WR]
    ef = phi - phid
    et = th - thd
    es = wrap_pi(psi - psid)
    def_ = dphi - dphid
    det = dth - dthd
    des = dpsi - dpsid
    u2 = g[G_IX] * (-ef - a0f * def_ + ddphid - a1f * (def_ + a0f * ef)
                    - g[G_CG1] * dth * dpsi + g[G_JR1] * dth * wr + kax * dphi * abs(dphi))
    u3 = g[G_IY] * (-et - a0t * det + ddthd - a1t * (det + a0t * et)
                    - g[G_CG2] * dphi * dpsi - g[G_JR2] * dphi * wr + kay * dth * abs(dth))
    u4 = g[G_IZ] * (-es - a0s * des + ddpsid - a1s * (des + a0s * es)
                    - g[G_CG3] * dphi * dth + kaz * dpsi * abs(dpsi))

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

    if not math.isfinite(u1 + u2 + u3 + u4 + p + q + r + phid + thd):
        return hold(mem, out, HELD_COMMAND)  # finite but absurd inputs overflowed
    u4, wr, sat = rotor_shape(u1, u2, u3, u4, g, sat)
    if not math.isfinite(u4 + wr):  # absurd moments overflowed in the rotor model
        return hold(mem, out, HELD_COMMAND)
    for i in range(O_SLIDING, NOUT):
        out[i] = math.nan  # no sliding surface or estimates
    return commit(mem, out, u1, u2, u3, u4, phid, dphid, thd, dthd, psid, p, q, r, wr, sat, dt)


@njit(cache=True)
def bsc_call(pos, vel, euler, euler_rate, pos_d, vel_d, acc_d, yaw_d, yaw_rate_d, yaw_acc_d, dt,
             buf, n_g, n_mem):
    """bsc_law from Python: the state's and reference's fields as they are (3-tuples and
    floats), gains, memory and scratch in one array (fewer arguments to convert), the command
    back as (code, u1, moments, angles, rates, saturated)."""
    g, mem, scr, out = split(buf, n_g, n_mem)
    load_inputs(scr, pos, vel, euler, euler_rate, pos_d, vel_d, acc_d, yaw_d, yaw_rate_d, yaw_acc_d)
    code = bsc_law(scr, dt, g, mem, out)
    return (code, out[0], (out[1], out[2], out[3]), (out[4], out[5], out[6]),
            (out[7], out[8], out[9]), out[10] != 0.0)


class BSC(ControllerBase):
    """Backstepping controller (Lemma 1; eqs. 10, 19, 20, 23). No internal estimates."""

    name = "bsc"
    _gains_cls = BscGains
    _call = staticmethod(bsc_call)

    def _law_gains(self, gains: BscGains) -> list:
        return [*gains.a0_pos_1_s, *gains.a1_pos_1_s, *gains.a0_att_1_s, *gains.a1_att_1_s]
