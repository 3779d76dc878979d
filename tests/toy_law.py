"""A toy law written as docs/laws.md says a new law is written: this one file (gains, the
compiled law from the kernel's pieces, its Python entry, its class) plus a registry entry
(tests/test_law_registry.py registers it for the test's duration).

The law is BSC with one gain per layer (a0 = a1 = k): each error then obeys
e'' + 2k e' + (1 + k^2) e = 0. Nothing here is numbered by hand: the gains block is declared.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from math import isfinite

from numba import njit

from controllers.kernel import (G_LAW, HELD_COMMAND, HELD_INPUT, I_ACCD, I_ERATE, I_YAWAD,
                                I_YAWD, M_WR, NOUT, O_SLIDING, attitude_errors, attitude_moments,
                                backstep, clamp_dt, command_filter, command_tuple, commit, hold,
                                inputs_finite, load_inputs, position_errors, rate_setpoint,
                                rotor_shape, split, thrust_and_angles)
from controllers.layout import Layout
from controllers.wrapper import ControllerBase


@dataclass(frozen=True, slots=True)
class ToyGains:
    k_pos_1_s: float = 2.5
    k_att_1_s: float = 12.0
    filter_wn_rad_s: float = 50.0

    def __post_init__(self):
        for n in ("k_pos_1_s", "k_att_1_s", "filter_wn_rad_s"):
            v = getattr(self, n)
            if not (isinstance(v, (int, float)) and isfinite(v) and v > 0.0):
                raise ValueError(f"{n} must be a positive finite number, not {v!r}")


GAINS = Layout("g toy", (("k_pos", 1), ("k_att", 1)), start=G_LAW)
K_POS, K_ATT = GAINS["k_pos"], GAINS["k_att"]


@njit(cache=True)
def toy_law(inp, dt, g, mem, out):
    if not inputs_finite(inp):
        return hold(mem, out, HELD_INPUT)
    dt = clamp_dt(dt)
    k = g[K_POS]
    ex, ey, ez, dex, dey, dez = position_errors(inp)
    v1 = backstep(ex, dex, inp[I_ACCD], k, k * (k * ex + dex))
    v2 = backstep(ey, dey, inp[I_ACCD + 1], k, k * (k * ey + dey))
    v3 = backstep(ez, dez, inp[I_ACCD + 2], k, k * (k * ez + dez))
    u1, phi_r, th_r, sat = thrust_and_angles(v1, v2, v3, inp[I_YAWD], g)
    phid, dphid, ddphid, thd, dthd, ddthd = command_filter(mem, phi_r, th_r, dt, g)
    k = g[K_ATT]
    ef, et, es, def_, det, des = attitude_errors(inp, phid, dphid, thd, dthd)
    nf = backstep(ef, def_, ddphid, k, k * (k * ef + def_))
    nt = backstep(et, det, ddthd, k, k * (k * et + det))
    ns = backstep(es, des, inp[I_YAWAD], k, k * (k * es + des))
    u2, u3, u4 = attitude_moments(g, nf, nt, ns, inp[I_ERATE], inp[I_ERATE + 1],
                                  inp[I_ERATE + 2], mem[M_WR], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    p, q, r = rate_setpoint(inp, ef, et, es, dphid, dthd, k, k, k)
    if not math.isfinite(u1 + u2 + u3 + u4 + p + q + r + phid + thd):
        return hold(mem, out, HELD_COMMAND)
    u4, wr, sat = rotor_shape(u1, u2, u3, u4, g, sat)
    if not math.isfinite(u4 + wr):
        return hold(mem, out, HELD_COMMAND)
    for i in range(O_SLIDING, NOUT):
        out[i] = math.nan  # no sliding surface or estimates
    return commit(mem, out, u1, u2, u3, u4, phid, dphid, thd, dthd, inp[I_YAWD], p, q, r, wr,
                  sat, dt)


@njit(cache=True)
def toy_call(pos, vel, euler, euler_rate, pos_d, vel_d, acc_d, yaw_d, yaw_rate_d, yaw_acc_d, dt,
             buf, n_g, n_mem):
    g, mem, scr, out = split(buf, n_g, n_mem)
    load_inputs(scr, pos, vel, euler, euler_rate, pos_d, vel_d, acc_d, yaw_d, yaw_rate_d, yaw_acc_d)
    return command_tuple(toy_law(scr, dt, g, mem, out), out)


class Toy(ControllerBase):
    name = "toy"
    _gains_cls = ToyGains
    _law = staticmethod(toy_law)
    _call = staticmethod(toy_call)

    def _law_gains(self, g: ToyGains) -> list:
        return GAINS.pack(k_pos=g.k_pos_1_s, k_att=g.k_att_1_s)
