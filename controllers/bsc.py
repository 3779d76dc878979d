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
from math import isfinite

from numba import njit

from .kernel import (G_KAI, G_KFM, G_LAW, HELD_COMMAND, HELD_INPUT, I_ACCD, I_ERATE, I_VEL,
                     I_YAWAD, I_YAWD, M_WR, NOUT, O_SLIDING, attitude_errors, attitude_moments,
                     backstep, clamp_dt, command_filter, command_tuple, commit, hold,
                     inputs_finite, load_inputs, rate_setpoint, rotor_shape, split,
                     thrust_and_angles, position_errors)
from .layout import Layout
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


# gains after the model block (Lemma 1's a0, a1 per axis)
GAINS = Layout("g bsc", (("a0_pos", 3), ("a1_pos", 3), ("a0_att", 3), ("a1_att", 3)), start=G_LAW)
A0_POS, A1_POS, A0_ATT, A1_ATT = (GAINS[f] for f in GAINS.fields)


@njit(cache=True)
def bsc_law(inp, dt, g, mem, out):
    """One BSC step over flat arrays (controllers.kernel): eqs. 10, 19, 20, 23."""
    if not inputs_finite(inp):
        return hold(mem, out, HELD_INPUT)
    dt = clamp_dt(dt)
    a0 = (g[A0_POS], g[A0_POS + 1], g[A0_POS + 2])
    a1 = (g[A1_POS], g[A1_POS + 1], g[A1_POS + 2])

    # position layer, eq. 19: nu = -e - a0 e' + q_dd_d - a1 (e' + a0 e); v = nu + (kf/m) q'
    ex, ey, ez, dex, dey, dez = position_errors(inp)
    ad = (inp[I_ACCD], inp[I_ACCD + 1], inp[I_ACCD + 2])
    v1 = backstep(ex, dex, ad[0], a0[0], a1[0] * (dex + a0[0] * ex)) + g[G_KFM] * inp[I_VEL]
    v2 = backstep(ey, dey, ad[1], a0[1], a1[1] * (dey + a0[1] * ey)) + g[G_KFM + 1] * inp[I_VEL + 1]
    v3 = backstep(ez, dez, ad[2], a0[2], a1[2] * (dez + a0[2] * ez)) + g[G_KFM + 2] * inp[I_VEL + 2]
    psid = inp[I_YAWD]
    u1, phi_r, th_r, sat = thrust_and_angles(v1, v2, v3, psid, g)
    phid, dphid, ddphid, thd, dthd, ddthd = command_filter(mem, phi_r, th_r, dt, g)

    # attitude layer, eq. 23 with departure 5: u = I (nu - f), the drag known
    a0 = (g[A0_ATT], g[A0_ATT + 1], g[A0_ATT + 2])
    a1 = (g[A1_ATT], g[A1_ATT + 1], g[A1_ATT + 2])
    ef, et, es, def_, det, des = attitude_errors(inp, phid, dphid, thd, dthd)
    nf = backstep(ef, def_, ddphid, a0[0], a1[0] * (def_ + a0[0] * ef))
    nt = backstep(et, det, ddthd, a0[1], a1[1] * (det + a0[1] * et))
    ns = backstep(es, des, inp[I_YAWAD], a0[2], a1[2] * (des + a0[2] * es))
    dphi, dth, dpsi = inp[I_ERATE], inp[I_ERATE + 1], inp[I_ERATE + 2]
    u2, u3, u4 = attitude_moments(g, nf, nt, ns, dphi, dth, dpsi, mem[M_WR],
                                  g[G_KAI] * dphi * abs(dphi), g[G_KAI + 1] * dth * abs(dth),
                                  g[G_KAI + 2] * dpsi * abs(dpsi), 0.0, 0.0, 0.0)
    # rate setpoint: the virtual rate eta_dot_d - a0 e, through W(eta)
    p, q, r = rate_setpoint(inp, ef, et, es, dphid, dthd, a0[0], a0[1], a0[2])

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
    return command_tuple(bsc_law(scr, dt, g, mem, out), out)


class BSC(ControllerBase):
    """Backstepping controller (Lemma 1; eqs. 10, 19, 20, 23). No internal estimates."""

    name = "bsc"
    _gains_cls = BscGains
    _law = staticmethod(bsc_law)  # the compiled law the offline engine flies
    _call = staticmethod(bsc_call)

    def _law_gains(self, gains: BscGains) -> list:
        return GAINS.pack(a0_pos=gains.a0_pos_1_s, a1_pos=gains.a1_pos_1_s,
                          a0_att=gains.a0_att_1_s, a1_att=gains.a1_att_1_s)
