"""Geometric tracking control on SE(3) (se3): T. Lee, M. Leok and N. H. McClamroch, "Geometric
tracking control of a quadrotor UAV on SE(3)", IEEE CDC 2010 (equations numbered as there).
Not the paper this project reproduces: a baseline from the field beside it.

Frames. Lee et al. write the world and body frames z-down (e3 points down, the thrust acts along
-R e3). The project's world is NWU and its body FLU, both z-up (controllers.types). Both are
right-handed, related by T = diag(1, -1, -1), a rotation by pi about x: R_lee = T R T,
x_lee = T x. The attitude equations keep their form under that change (J W_dot + W x J W = M is
frame-covariant), and the translational law becomes, with A = T^T A_lee:

    A   = -kx ex - kv ev + m g e3 + m x_dd_d + kf v              (the paper's eq. 15 inside)
    f   = A . R e3                                                eq. 15 (here + not -: e3 up)
    b3d = A / |A|                                                 (desired attitude,
    b2d = (b3d x b1d) / |b3d x b1d|,  Rd = [b2d x b3d, b2d, b3d]  section III; b1d the heading)
    eR  = 1/2 vee(Rd^T R - R^T Rd),   eW = W - R^T Rd Wd          eqs. 10-11
    M   = -kR eR - kW eW + W x J W - J (W^ R^T Rd Wd - R^T Rd Wd_dot)    eq. 16

with ex = x - xd, ev = v - vd in NWU, b1d = (cos psi_d, sin psi_d, 0) from the reference yaw.
The term kf v cancels the model's known translational drag (the paper's model has none; the
project's laws all cancel the model's drift, docs/paper.md departure 5). A is limited as the
other laws limit their virtual acceleration (controllers.kernel.thrust_and_angles: lift floor,
tilt, full thrust). f is kept at or above the other laws' lift floor, 0.1 m g (flagged as
saturated): tilted away from b3d by more than ~84 deg eq. 15 asks for nothing or a pull, and with
no thrust the rotors, which only push, give no moment either.

Wd and Wd_dot. The references carry no jerk or snap in the compiled engine, and b3d depends on
the vehicle's own acceleration through ev, so Rd is not differentiated analytically. As the
other laws do with their desired angles (docs/paper.md, section 5.2), b3d passes through the
critically damped command filter (x'' = wn^2 (r - x) - 2 wn x', per component, discretised
exactly for a held input). Its output and two derivatives give b3d, b3d_dot, b3d_ddot after
normalisation; b1d's derivatives come from the reference's yaw rate and acceleration; Rd_dot and
Rd_ddot follow from the desired-attitude construction differentiated, and Wd = vee(Rd^T Rd_dot),
Wd_dot = vee(Rd^T Rd_ddot) (the W^2 part of Rd^T Rd_ddot is symmetric). Finite differences of
Rd would amplify the position noise twice; the filter is what every law of the project uses.

The model. The project's vehicle follows eq. 8 of the reproduced paper, in Euler-angle rates
(I eta_dd = u - f(eta_dot)), not the rigid body J W_dot + W x J W = M. The law therefore asks
for the body angular acceleration eq. 16 gives the rigid body,

    W_dot* = J^-1 (-kR eR - kW eW) - (W x R^T Rd Wd - R^T Rd Wd_dot)

and sends the moments u = J (eta_dd* - f) that give it on the model, eta_dd* =
W(eta)^-1 (W_dot* - W(eta)_dot eta_dot), f the model's drift (gyroscopic coupling, rotor
gyroscopic term, angular drag, as in BSC). On the model the closed attitude loop is then exactly
eq. 16's, so Proposition 1's exponential stability holds (away from theta = +-90 deg, where the
Euler-rate model itself is singular). Near hover W(eta) = I and u = M to second order.

Outputs: thrust f, moments u, the desired attitude as the ZYX Euler angles of Rd, and the body
rate setpoint R^T Rd Wd - (kR / kW) eR: the rate at which eq. 16's feedback part vanishes
(what a rate-setpoint autopilot is asked to follow).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from math import asin, atan2, cos, exp, isfinite, sin, sqrt

from numba import njit

from .kernel import (G_CG1, G_CG2, G_CG3, G_G, G_IX, G_IY, G_IZ, G_JR1, G_JR2, G_KAI, G_KFM,
                     G_LAW, G_M, G_WMIN, G_WN, HELD_COMMAND, HELD_INPUT, M_HAS_FS, M_LAW, M_WR, NOUT,
                     O_C1, O_SLIDING, OK, clamp_dt, command_tuple, commit, euler_to_body, hold,
                     I_ACCD, I_YAWAD, I_YAWD, I_YAWRD, inputs_finite, load_inputs,
                     position_errors, rotor_shape, split, state_of, thrust_and_angles)
from .layout import Layout
from .wrapper import ControllerBase


def _positive(name: str, v) -> None:
    if not (isinstance(v, (int, float)) and isfinite(v) and v > 0.0):
        raise ValueError(f"{name} must be a positive finite number, not {v!r}")


@dataclass(frozen=True, slots=True)
class Se3Gains:
    """Lee et al.'s gains in the paper's units: kx [N/m], kv [N s/m], kR [N m/rad],
    kW [N m s/rad]; filter_wn_rad_s: the command filter on b3d (module docstring)."""

    kx_n_m: float = 4.86
    kv_n_s_m: float = 2.92
    kr_nm_rad: float = 0.86
    kw_nm_s_rad: float = 0.115
    filter_wn_rad_s: float = 50.0

    def __post_init__(self):
        for n in ("kx_n_m", "kv_n_s_m", "kr_nm_rad", "kw_nm_s_rad", "filter_wn_rad_s"):
            _positive(n, getattr(self, n))


# gains after the model block
GAINS = Layout("g se3", (("kx_m", 1), ("kv_m", 1), ("kr", 1), ("kw", 1), ("kr_kw", 1)), start=G_LAW)
S_KX, S_KV, S_KR, S_KW, S_KRW = (GAINS[f] for f in GAINS.fields)
N_G_SE3 = GAINS.size
# memory after the common block: the b3d filter (value[3], rate[3])
MEMORY = Layout("mem se3", (("b3d", 3), ("b3d_rate", 3)), start=M_LAW)
F_X, F_V = MEMORY["b3d"], MEMORY["b3d_rate"]
N_MEM = MEMORY.size
# out used as scratch before the diagnostics are written: the new filter state (6) and the
# model's accelerations for the command sent (world v_dot[3], body W_dot[3]; l1-se3's predictor)
O_FNEW, O_ACC = O_SLIDING, O_C1


@njit(cache=True)
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(cache=True)
def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@njit(cache=True)
def _lin(sa, a, sb, b, sc, c):
    """sa a + sb b + sc c."""
    return (sa * a[0] + sb * b[0] + sc * c[0], sa * a[1] + sb * b[1] + sc * c[1],
            sa * a[2] + sb * b[2] + sc * c[2])


@njit(cache=True)
def unit_derivs(x, xd, xdd):
    """b = x / |x| and its first two time derivatives, from x and its derivatives."""
    n = sqrt(_dot(x, x))
    b = (x[0] / n, x[1] / n, x[2] / n)
    nd = _dot(b, xd)
    bd = _lin(1.0 / n, xd, -nd / n, b, 0.0, b)
    ndd = _dot(bd, xd) + _dot(b, xdd)
    bdd = _lin(1.0 / n, xdd, -2.0 * nd / n, bd, -ndd / n, b)
    return b, bd, bdd


@njit(cache=True)
def desired_frame(x, xd, xdd, psid, dpsid, ddpsid):
    """Eqs. 16-18 and their derivatives: from the filtered b3d (x, x', x'') and the heading
    b1d(psi_d), the columns (b1, b2, b3) of Rd, Wd and Wd_dot (desired body frame)."""
    b3, b3d, b3dd = unit_derivs(x, xd, xdd)
    c, s = cos(psid), sin(psid)
    h = (c, s, 0.0)
    hd = (-s * dpsid, c * dpsid, 0.0)
    hdd = (-c * dpsid * dpsid - s * ddpsid, -s * dpsid * dpsid + c * ddpsid, 0.0)
    cv = _cross(b3, h)
    cvd = _lin(1.0, _cross(b3d, h), 1.0, _cross(b3, hd), 0.0, h)
    cvdd = _lin(1.0, _cross(b3dd, h), 2.0, _cross(b3d, hd), 1.0, _cross(b3, hdd))
    b2, b2d, b2dd = unit_derivs(cv, cvd, cvdd)
    b1 = _cross(b2, b3)
    b1d = _lin(1.0, _cross(b2d, b3), 1.0, _cross(b2, b3d), 0.0, b3)
    b1dd = _lin(1.0, _cross(b2dd, b3), 2.0, _cross(b2d, b3d), 1.0, _cross(b2, b3dd))
    # Rd^T Rd_dot has entries bi . bj_dot: its vee is (b3.b2', b1.b3', b2.b1')
    wd = (_dot(b3, b2d), _dot(b1, b3d), _dot(b2, b1d))
    wdd = (_dot(b3d, b2d) + _dot(b3, b2dd), _dot(b1d, b3d) + _dot(b1, b3dd),
           _dot(b2d, b1d) + _dot(b2, b1dd))
    return b1, b2, b3, wd, wdd


@njit(cache=True)
def _filter1(x, v, r, wn, ewt, dt):
    """One channel of the critically damped command filter (controllers.kernel.command_filter's
    arithmetic): (x, x', x'') after dt with input r held."""
    e0 = x - r
    b = v + wn * e0
    e1 = (e0 + b * dt) * ewt
    v1 = (v - wn * dt * b) * ewt
    return r + e1, v1, -wn * (wn * e1 + 2.0 * v1)


@njit(cache=True)
def se3_core(inp, dt, g, mem, out, av0, av1, av2, aw0, aw1, aw2):
    """Eqs. 15-19 with an adaptive correction subtracted: (av) [m/s^2, world] from the desired
    acceleration A/m, (aw) [rad/s^2, body] from the desired angular acceleration (zeros: the
    plain law). Returns (code, u1, u2, u3, u4, phid, dphid, thd, dthd, psid_out, p, q, r, wr,
    sat); leaves the new filter state in out[O_FNEW:+6] and the model's accelerations for the
    command in out[O_ACC:+6]. Memory is not changed (the caller commits)."""
    dt = clamp_dt(dt)
    _, _, _, vx, vy, vz, phi, th, psi, dphi, dth, dpsi = state_of(inp)
    psid, dpsid, ddpsid = inp[I_YAWD], inp[I_YAWRD], inp[I_YAWAD]
    ex, ey, ez, dex, dey, dez = position_errors(inp)
    kx, kv = g[S_KX], g[S_KV]
    kfx, kfy, kfz = g[G_KFM], g[G_KFM + 1], g[G_KFM + 2]

    # eq. 15's A / m less g e3 (the virtual acceleration the other laws limit), with the drag
    a1 = -kx * ex - kv * dex + inp[I_ACCD] + kfx * vx - av0
    a2 = -kx * ey - kv * dey + inp[I_ACCD + 1] + kfy * vy - av1
    a3 = -kx * ez - kv * dez + inp[I_ACCD + 2] + kfz * vz - av2
    amag, phr, thr, sat = thrust_and_angles(a1, a2, a3, psid, g)
    amag = amag / g[G_M]  # |A| / m after the limits, along b3d
    cpr, spr, ctr, str_ = cos(phr), sin(phr), cos(thr), sin(thr)
    cps, sps = cos(psid), sin(psid)
    b3r = (cps * str_ * cpr + sps * spr, sps * str_ * cpr - cps * spr, ctr * cpr)

    # the current attitude R = Rz(psi) Ry(theta) Rx(phi), its columns r1, r2, r3
    cf, sf, ct, st, cs, ss = cos(phi), sin(phi), cos(th), sin(th), cos(psi), sin(psi)
    r1 = (cs * ct, ss * ct, -st)
    r2 = (cs * st * sf - ss * cf, ss * st * sf + cs * cf, ct * sf)
    r3 = (cs * st * cf + ss * sf, ss * st * cf - cs * sf, ct * cf)
    m = g[G_M]
    u1 = m * amag * _dot(b3r, r3)  # eq. 15
    if u1 < m * g[G_WMIN]:  # tilted away by more than ~84 deg: keep the lift floor, so the
        u1 = m * g[G_WMIN]  # rotors keep moment authority (they cannot pull down anyway)
        sat = True

    # the command filter on b3d
    if mem[M_HAS_FS] == 0.0:
        x, xd, xdd = b3r, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    else:
        wn = g[G_WN]
        ewt = exp(-wn * dt)
        x0, v0, c0 = _filter1(mem[F_X], mem[F_V], b3r[0], wn, ewt, dt)
        x1, v1, c1 = _filter1(mem[F_X + 1], mem[F_V + 1], b3r[1], wn, ewt, dt)
        x2, v2, c2 = _filter1(mem[F_X + 2], mem[F_V + 2], b3r[2], wn, ewt, dt)
        x, xd, xdd = (x0, x1, x2), (v0, v1, v2), (c0, c1, c2)
    b1, b2, b3, wd, wdd = desired_frame(x, xd, xdd, psid, dpsid, ddpsid)

    # eqs. 10-11: errors; R^T Rd y = (ri . (Rd y))
    e32 = _dot(b3, r2)
    e23 = _dot(b2, r3)
    e13 = _dot(b1, r3)
    e31 = _dot(b3, r1)
    e21 = _dot(b2, r1)
    e12 = _dot(b1, r2)
    er0, er1, er2 = 0.5 * (e32 - e23), 0.5 * (e13 - e31), 0.5 * (e21 - e12)
    wdw = _lin(wd[0], b1, wd[1], b2, wd[2], b3)
    wddw = _lin(wdd[0], b1, wdd[1], b2, wdd[2], b3)
    wdb = (_dot(r1, wdw), _dot(r2, wdw), _dot(r3, wdw))
    wddb = (_dot(r1, wddw), _dot(r2, wddw), _dot(r3, wddw))
    wp, wq, wr_ = euler_to_body(sf, cf, st, ct, dphi, dth, dpsi)  # W = W(eta) eta_dot, FLU
    ew0, ew1, ew2 = wp - wdb[0], wq - wdb[1], wr_ - wdb[2]

    # eq. 16 as an angular acceleration: J^-1 (-kR eR - kW eW) - (W x R^T Rd Wd - R^T Rd Wd_dot)
    kr, kw = g[S_KR], g[S_KW]
    ix, iy, iz = g[G_IX], g[G_IY], g[G_IZ]
    wxw = _cross((wp, wq, wr_), wdb)
    dw0 = (-kr * er0 - kw * ew0) / ix - wxw[0] + wddb[0] - aw0
    dw1 = (-kr * er1 - kw * ew1) / iy - wxw[1] + wddb[1] - aw1
    dw2 = (-kr * er2 - kw * ew2) / iz - wxw[2] + wddb[2] - aw2
    # on the model: eta_dd* = W(eta)^-1 (W_dot* - W_dot(eta) eta_dot), u = J (eta_dd* - f)
    q0 = dw0 + ct * dth * dpsi
    q1 = dw1 + sf * dphi * dth - (cf * ct * dphi - sf * st * dth) * dpsi
    q2 = dw2 + cf * dphi * dth + (sf * ct * dphi + cf * st * dth) * dpsi
    tt = st / ct
    nf = q0 + sf * tt * q1 + cf * tt * q2
    nt = cf * q1 - sf * q2
    ns = (sf * q1 + cf * q2) / ct
    wrot = mem[M_WR]
    kax, kay, kaz = g[G_KAI], g[G_KAI + 1], g[G_KAI + 2]
    u2 = ix * (nf - g[G_CG1] * dth * dpsi + g[G_JR1] * dth * wrot + kax * dphi * abs(dphi))
    u3 = iy * (nt - g[G_CG2] * dphi * dpsi - g[G_JR2] * dphi * wrot + kay * dth * abs(dth))
    u4 = iz * (ns - g[G_CG3] * dphi * dth + kaz * dpsi * abs(dpsi))

    # the rate setpoint R^T Rd Wd - (kR / kW) eR, and Rd as ZYX Euler angles
    krw = g[S_KRW]
    p = wdb[0] - krw * er0
    q = wdb[1] - krw * er1
    r = wdb[2] - krw * er2
    phid = atan2(b2[2], b3[2])
    sd = -b1[2]
    thd = asin(-1.0 if sd < -1.0 else 1.0 if sd > 1.0 else sd)
    psio = atan2(b1[1], b1[0])
    cfd, sfd = cos(phid), sin(phid)
    dphid = wd[0] + (sfd * wd[1] + cfd * wd[2]) * (sd / cos(thd))
    dthd = cfd * wd[1] - sfd * wd[2]

    if not math.isfinite(u1 + u2 + u3 + u4 + p + q + r + phid + thd + dphid + dthd):
        return HELD_COMMAND, u1, u2, u3, u4, phid, dphid, thd, dthd, psio, p, q, r, wrot, sat
    u4, wrn, sat = rotor_shape(u1, u2, u3, u4, g, sat)
    if not math.isfinite(u4 + wrn):
        return HELD_COMMAND, u1, u2, u3, u4, phid, dphid, thd, dthd, psio, p, q, r, wrot, sat

    # the model's accelerations for the command as sent (l1-se3's state predictor)
    out[O_ACC] = u1 / m * r3[0] - kfx * vx
    out[O_ACC + 1] = u1 / m * r3[1] - kfy * vy
    out[O_ACC + 2] = u1 / m * r3[2] - g[G_G] - kfz * vz
    ef = u2 / ix + g[G_CG1] * dth * dpsi - g[G_JR1] * dth * wrot - kax * dphi * abs(dphi)
    et = u3 / iy + g[G_CG2] * dphi * dpsi + g[G_JR2] * dphi * wrot - kay * dth * abs(dth)
    es = u4 / iz + g[G_CG3] * dphi * dth - kaz * dpsi * abs(dpsi)
    out[O_ACC + 3] = ef - st * es - ct * dth * dpsi
    out[O_ACC + 4] = cf * et + sf * ct * es - sf * dphi * dth + (cf * ct * dphi - sf * st * dth) * dpsi
    out[O_ACC + 5] = -sf * et + cf * ct * es - cf * dphi * dth - (sf * ct * dphi + cf * st * dth) * dpsi
    for i in range(3):
        out[O_FNEW + i] = x[i]
        out[O_FNEW + 3 + i] = xd[i]
    return OK, u1, u2, u3, u4, phid, dphid, thd, dthd, psio, p, q, r, wrn, sat


@njit(cache=True)
def store_filter(mem, out):
    for i in range(6):
        mem[F_X + i] = out[O_FNEW + i]


@njit(cache=True)
def se3_law(inp, dt, g, mem, out):
    """One se3 step over flat arrays (controllers.kernel): eqs. 10, 11, 15, 16."""
    if not inputs_finite(inp):
        return hold(mem, out, HELD_INPUT)
    (code, u1, u2, u3, u4, phid, dphid, thd, dthd, psid, p, q, r, wr,
     sat) = se3_core(inp, dt, g, mem, out, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    if code != OK:
        return hold(mem, out, code)
    store_filter(mem, out)
    for i in range(O_SLIDING, NOUT):
        out[i] = math.nan  # no sliding surface or estimates
    return commit(mem, out, u1, u2, u3, u4, phid, dphid, thd, dthd, psid, p, q, r, wr, sat,
                  clamp_dt(dt))


@njit(cache=True)
def se3_call(pos, vel, euler, euler_rate, pos_d, vel_d, acc_d, yaw_d, yaw_rate_d, yaw_acc_d, dt,
             buf, n_g, n_mem):
    """se3_law from Python (as controllers.bsc.bsc_call)."""
    g, mem, scr, out = split(buf, n_g, n_mem)
    load_inputs(scr, pos, vel, euler, euler_rate, pos_d, vel_d, acc_d, yaw_d, yaw_rate_d, yaw_acc_d)
    return command_tuple(se3_law(scr, dt, g, mem, out), out)


class SE3(ControllerBase):
    """Lee, Leok and McClamroch's geometric tracking controller (module docstring)."""

    name = "se3"
    _gains_cls = Se3Gains
    _law = staticmethod(se3_law)  # the compiled law the offline engine flies
    _call = staticmethod(se3_call)
    _law_mem = N_MEM

    def _law_gains(self, g: Se3Gains) -> list:
        m = self.model.mass_kg
        return GAINS.pack(kx_m=g.kx_n_m / m, kv_m=g.kv_n_s_m / m, kr=g.kr_nm_rad, kw=g.kw_nm_s_rad,
                          kr_kw=g.kr_nm_rad / g.kw_nm_s_rad)
