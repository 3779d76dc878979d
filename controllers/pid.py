"""A cascaded PID baseline in PX4's style (mc_pos_control PositionControl, mc_att_control
AttitudeControl, lib/rate_control RateControl), producing the same Command as the paper's laws.
It is not in the paper: it is the yardstick a PX4 user would compare against.

    position P      v_sp = v_d + Kp_pos (p_d - p)           (horizontal norm and |v_z| limited)
    velocity PID    a_sp = a_d + Kp_vel (v_sp - v) + int Ki_vel (v_sp - v) - Kd_vel dv/dt
    thrust/attitude u1, phi_d, theta_d from a_sp by eqs. 10 and 20 (tilt and thrust limited),
                    phi_d, theta_d through the command filter (its rates are the feed-forward)
    attitude P      eta_dot_sp = eta_dot_d + Kp_att (eta_d - eta), omega_sp = W(eta) eta_dot_sp
                    (body-rate setpoint, each axis limited to rate_max)
    rate PID + FF   tau = I (Kp_rate (omega_sp - omega) + int Ki_rate (...) - Kd_rate domega/dt
                    + ff_rate domega_d/dt),  omega = W(eta) eta_dot, domega_d/dt = W(eta) eta_dd_d

No model knowledge beyond mass, inertia and the rotor mixing (no drag or gyroscopic
compensation). Integrators stop while thrust, tilt, yaw or a rotor is saturated (PX4's
anti-windup) and are clamped to limits.
The measured-derivative terms use a first-order low-pass at d_lpf_hz, as PX4 filters D.
Gains are in physical units: velocity and rate P are bandwidths [1/s], I in [1/s^2].
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from math import cos, exp, isfinite, pi, sin, sqrt

from numba import njit

from .common import ControllerStatus
from .kernel import (G_IX, G_IY, G_IZ, G_LAW, HELD_COMMAND, HELD_INPUT, M_LAW, NOUT,
                     O_SLIDING, clamp_dt, command_filter, commit, hold, inputs_finite, load_inputs,
                     reference_of, rotor_shape, split, state_of, thrust_and_angles,
                     wrap_pi, euler_to_body, command_tuple)
from .layout import Layout
from .wrapper import ControllerBase


def _check3(name: str, v, allow_zero: bool) -> None:
    ok = len(v) == 3 and all(isinstance(x, (int, float)) and isfinite(x)
                             and (x >= 0.0 if allow_zero else x > 0.0) for x in v)
    if not ok:
        raise ValueError(f"{name} must be three {'non-negative' if allow_zero else 'positive'} finite numbers, not {v!r}")


@dataclass(frozen=True, slots=True)
class PidGains:
    """Per-axis gains, (x, y, z) for position/velocity and (roll, pitch, yaw) for attitude
    and body rates."""

    pos_p_1_s: tuple = (1.5, 1.5, 1.5)
    vel_p_1_s: tuple = (4.0, 4.0, 6.0)
    vel_i_1_s2: tuple = (2.0, 2.0, 4.0)
    vel_d: tuple = (0.0, 0.0, 0.0)
    vel_int_max_m_s2: float = 3.0
    vel_max_xy_m_s: float = 3.0
    vel_max_z_m_s: float = 2.0
    att_p_1_s: tuple = (12.0, 12.0, 5.0)
    rate_max_rad_s: tuple = (4.0, 4.0, 2.0)
    rate_p_1_s: tuple = (60.0, 60.0, 25.0)
    rate_i_1_s2: tuple = (100.0, 100.0, 30.0)
    rate_d: tuple = (0.0, 0.0, 0.0)
    rate_ff: tuple = (1.0, 1.0, 1.0)
    rate_int_max_rad_s2: float = 20.0
    d_lpf_hz: float = 30.0
    filter_wn_rad_s: float = 50.0

    def __post_init__(self):
        for n in ("pos_p_1_s", "vel_p_1_s", "att_p_1_s", "rate_p_1_s", "rate_max_rad_s"):
            _check3(n, getattr(self, n), allow_zero=False)
        for n in ("vel_i_1_s2", "vel_d", "rate_i_1_s2", "rate_d", "rate_ff"):
            _check3(n, getattr(self, n), allow_zero=True)
        for n in ("vel_int_max_m_s2", "vel_max_xy_m_s", "vel_max_z_m_s", "rate_int_max_rad_s2",
                  "d_lpf_hz", "filter_wn_rad_s"):
            v = getattr(self, n)
            if not (isinstance(v, (int, float)) and v > 0.0 and isfinite(v)):
                raise ValueError(f"{n} must be a positive finite number, not {v!r}")


# gains after the model block (limits with their negatives, so the law does not negate)
GAINS = Layout("g pid", (
    ("pos_p", 3), ("vel_p", 3), ("vel_d", 3), ("vz_lim", 2), ("vxy_max", 1), ("vxy_max2", 1),
    ("att_p", 3), ("rate_max", 3), ("neg_rate_max", 3), ("rate_p", 3), ("rate_d", 3),
    ("rate_ff", 3), ("vel_i", 3), ("vel_i_lim", 2), ("rate_i", 3), ("rate_i_lim", 2),
    ("neg_lpf_w", 1)), start=G_LAW)
P_POS, P_VEL, P_VD, P_VLIM = GAINS["pos_p"], GAINS["vel_p"], GAINS["vel_d"], GAINS["vz_lim"]
P_ATT, P_RMAX, P_NRMAX = GAINS["att_p"], GAINS["rate_max"], GAINS["neg_rate_max"]
P_RP, P_RD, P_RFF = GAINS["rate_p"], GAINS["rate_d"], GAINS["rate_ff"]
P_VI, P_RI, P_LPF = GAINS["vel_i"], GAINS["rate_i"], GAINS["neg_lpf_w"]
P_VXY, P_VXY2, P_VILIM, P_RILIM = (GAINS["vxy_max"], GAINS["vxy_max2"], GAINS["vel_i_lim"],
                                    GAINS["rate_i_lim"])
# memory after the common block: integrators, the previous measurement, low-passed derivatives
MEMORY = Layout("mem pid", (("vel_i", 3), ("rate_i", 3), ("has_prev", 1), ("prev", 6),
                            ("dv", 6)), start=M_LAW)
B_VI, B_RI, B_HAS_PREV, B_PREV, B_DV = (MEMORY[f] for f in MEMORY.fields)
N_MEM = MEMORY.size


@njit(cache=True)
def _lim(v, lo, hi):
    return lo if v < lo else hi if v > hi else v


@njit(cache=True)
def pid_law(inp, dt, g, mem, out):
    """One step of the PX4-style cascade over flat arrays (controllers.kernel)."""
    if not inputs_finite(inp):
        return hold(mem, out, HELD_INPUT)
    dt = clamp_dt(dt)
    x, y, z, vx, vy, vz, phi, th, psi, dphi, dth, dpsi = state_of(inp)
    xd, yd, zd, vxd, vyd, vzd, axd, ayd, azd, psid, dpsid, ddpsid = reference_of(inp)

    # measured body rates omega = W(eta) eta_dot
    sf, cf = sin(phi), cos(phi)
    st, ct = sin(th), cos(th)
    wp, wq, wrr = euler_to_body(sf, cf, st, ct, dphi, dth, dpsi)
    meas = (vx, vy, vz, wp, wq, wrr)

    # low-passed measured derivatives for the D terms
    a = exp(g[P_LPF] * dt)
    b = (1.0 - a) / dt
    dv = out[O_SLIDING:O_SLIDING + 6]  # (out as scratch: set to NaN or overwritten by a hold)
    for i in range(6):
        dv[i] = a * mem[B_DV + i] + b * (meas[i] - mem[B_PREV + i]) if mem[B_HAS_PREV] != 0.0 else 0.0

    # position P -> velocity setpoint (PX4: feed-forward plus P, then limited)
    vsx = vxd + g[P_POS] * (xd - x)
    vsy = vyd + g[P_POS + 1] * (yd - y)
    vsz = _lim(vzd + g[P_POS + 2] * (zd - z), g[P_VLIM + 1], g[P_VLIM])
    h2 = vsx * vsx + vsy * vsy
    if h2 > g[P_VXY2]:
        k = g[P_VXY] / sqrt(h2)
        vsx *= k
        vsy *= k

    # velocity PID with acceleration feed-forward
    evx, evy, evz = vsx - vx, vsy - vy, vsz - vz
    vix, viy, viz = mem[B_VI], mem[B_VI + 1], mem[B_VI + 2]
    asx = axd + g[P_VEL] * evx + vix - g[P_VD] * dv[0]
    asy = ayd + g[P_VEL + 1] * evy + viy - g[P_VD + 1] * dv[1]
    asz = azd + g[P_VEL + 2] * evz + viz - g[P_VD + 2] * dv[2]
    u1, phi_r, th_r, sat = thrust_and_angles(asx, asy, asz, psid, g)
    phid, dphid, ddphid, thd, dthd, ddthd = command_filter(mem, phi_r, th_r, dt, g)

    # attitude P -> body-rate setpoint
    ef = phid - phi
    et = thd - th
    es = wrap_pi(psid - psi)
    rf = dphid + g[P_ATT] * ef
    rt = dthd + g[P_ATT + 1] * et
    rs = dpsid + g[P_ATT + 2] * es
    p, q, r = euler_to_body(sf, cf, st, ct, rf, rt, rs)
    p = _lim(p, g[P_NRMAX], g[P_RMAX])
    q = _lim(q, g[P_NRMAX + 1], g[P_RMAX + 1])
    r = _lim(r, g[P_NRMAX + 2], g[P_RMAX + 2])
    # angular-acceleration feed-forward W(eta) eta_dd_d (the W_dot eta_dot part is dropped)
    fp, fq, fr = euler_to_body(sf, cf, st, ct, ddphid, ddthd, ddpsid)

    # rate PID + feed-forward -> moments
    rip, riq, rir = mem[B_RI], mem[B_RI + 1], mem[B_RI + 2]
    ep, eq, er = p - wp, q - wq, r - wrr
    u2 = g[G_IX] * (g[P_RP] * ep + rip - g[P_RD] * dv[3] + g[P_RFF] * fp)
    u3 = g[G_IY] * (g[P_RP + 1] * eq + riq - g[P_RD + 1] * dv[4] + g[P_RFF + 1] * fq)
    u4 = g[G_IZ] * (g[P_RP + 2] * er + rir - g[P_RD + 2] * dv[5] + g[P_RFF + 2] * fr)

    if not math.isfinite(u1 + u2 + u3 + u4 + p + q + r + phid + thd):
        return hold(mem, out, HELD_COMMAND)  # finite but absurd inputs overflowed
    u4, wr, sat = rotor_shape(u1, u2, u3, u4, g, sat)
    if not math.isfinite(u4 + wr):  # absurd moments overflowed in the rotor model
        return hold(mem, out, HELD_COMMAND)
    if not sat:  # anti-windup: integrate only on commands the vehicle can follow
        vlim, nvlim = g[P_VILIM], g[P_VILIM + 1]
        mem[B_VI] = _lim(vix + g[P_VI] * evx * dt, nvlim, vlim)
        mem[B_VI + 1] = _lim(viy + g[P_VI + 1] * evy * dt, nvlim, vlim)
        mem[B_VI + 2] = _lim(viz + g[P_VI + 2] * evz * dt, nvlim, vlim)
        rlim, nrlim = g[P_RILIM], g[P_RILIM + 1]
        mem[B_RI] = _lim(rip + g[P_RI] * ep * dt, nrlim, rlim)
        mem[B_RI + 1] = _lim(riq + g[P_RI + 1] * eq * dt, nrlim, rlim)
        mem[B_RI + 2] = _lim(rir + g[P_RI + 2] * er * dt, nrlim, rlim)
    for i in range(6):
        mem[B_DV + i] = dv[i]
        mem[B_PREV + i] = meas[i]
    mem[B_HAS_PREV] = 1.0
    for i in range(O_SLIDING, NOUT):
        out[i] = math.nan  # no sliding surface or estimates
    return commit(mem, out, u1, u2, u3, u4, phid, dphid, thd, dthd, psid, p, q, r, wr, sat, dt)


@njit(cache=True)
def pid_call(pos, vel, euler, euler_rate, pos_d, vel_d, acc_d, yaw_d, yaw_rate_d, yaw_acc_d, dt,
             buf, n_g, n_mem):
    """pid_law from Python (as controllers.bsc.bsc_call)."""
    g, mem, scr, out = split(buf, n_g, n_mem)
    load_inputs(scr, pos, vel, euler, euler_rate, pos_d, vel_d, acc_d, yaw_d, yaw_rate_d, yaw_acc_d)
    return command_tuple(pid_law(scr, dt, g, mem, out), out)


class PID(ControllerBase):
    """Cascaded P / PID / P / PID controller in PX4's structure (see module docstring)."""

    name = "pid"
    _gains_cls = PidGains
    _law = staticmethod(pid_law)  # the compiled law the offline engine flies
    _call = staticmethod(pid_call)
    _law_mem = N_MEM

    def _law_gains(self, g: PidGains) -> list:
        zmax, xymax = g.vel_max_z_m_s, g.vel_max_xy_m_s
        vlim, rlim = g.vel_int_max_m_s2, g.rate_int_max_rad_s2
        return GAINS.pack(
            pos_p=g.pos_p_1_s, vel_p=g.vel_p_1_s, vel_d=g.vel_d, vz_lim=(zmax, -zmax),
            vxy_max=xymax, vxy_max2=xymax * xymax, att_p=g.att_p_1_s, rate_max=g.rate_max_rad_s,
            neg_rate_max=[-v for v in g.rate_max_rad_s], rate_p=g.rate_p_1_s, rate_d=g.rate_d,
            rate_ff=g.rate_ff, vel_i=g.vel_i_1_s2, vel_i_lim=(vlim, -vlim), rate_i=g.rate_i_1_s2,
            rate_i_lim=(rlim, -rlim), neg_lpf_w=-2.0 * pi * g.d_lpf_hz)

    @property
    def status(self) -> ControllerStatus:
        m = self._mem
        return ControllerStatus(**self._status_common(), integrators=tuple(m[B_VI:B_VI + 6].tolist()))
