"""The bundled vehicle's inner-loop arithmetic, compiled (numba, cache=True): the measured-
derivative filters, PX4's rate PID, the quaternion attitude loop and the position/velocity
cascade, and the quaternion helpers they use. sim_bridge/inner.py keeps the loops' structure
(demand kinds, yaw hold, climb-rate control, the safe fallback) and calls these;
tests/test_inner_kernel.py checks them against the plain formulas.

These functions call only compiled functions of this file (controllers/jit.py: the vehicle's
kernels keep numba's per-file cache stamp). Gains and memory are flat float64 arrays, laid out
by the index constants beside each loop; vectors come and go as float tuples.

Filter state `st`: body rates [3], previous body rates [3], have previous rates, angular
acceleration [3], previous velocity [3], have previous velocity, velocity derivative [3].
"""
from __future__ import annotations

import math

from numba import njit

ST_RATE, ST_PREV_RATE, ST_HAS_RATE, ST_ANG_ACC = 0, 3, 6, 7
ST_PREV_VEL, ST_HAS_VEL, ST_VEL_DOT = 10, 13, 14
N_ST = 17
RATE_ERR_SCALE = math.radians(400.0)  # the rate integrator's gain shrinks for larger errors


@njit(cache=True)
def filter_derivatives(x, dt, cutoff_hz, st):
    """Body rates omega = W(eta) eta_dot from the 12-state x, then the low-passed angular
    acceleration (D-term cutoff, 0: off) and velocity derivative (5 Hz, as PX4's) into st.
    Returns the body rates."""
    sphi, cphi = math.sin(x[6]), math.cos(x[6])
    sth, cth = math.sin(x[7]), math.cos(x[7])
    rate = (x[9] - sth * x[11], cphi * x[10] + sphi * cth * x[11], -sphi * x[10] + cphi * cth * x[11])
    a = 1.0 if cutoff_hz <= 0.0 else dt / (dt + 1.0 / (2.0 * math.pi * cutoff_hz))
    av = dt / (dt + 1.0 / (2.0 * math.pi * 5.0))
    for k in range(3):
        if st[ST_HAS_RATE] != 0.0:
            f = st[ST_ANG_ACC + k]
            st[ST_ANG_ACC + k] = f + a * ((rate[k] - st[ST_PREV_RATE + k]) / dt - f)
        st[ST_PREV_RATE + k] = rate[k]
        st[ST_RATE + k] = rate[k]
        if st[ST_HAS_VEL] != 0.0:
            f = st[ST_VEL_DOT + k]
            st[ST_VEL_DOT + k] = f + av * ((x[3 + k] - st[ST_PREV_VEL + k]) / dt - f)
        st[ST_PREV_VEL + k] = x[3 + k]
    st[ST_HAS_RATE] = 1.0
    st[ST_HAS_VEL] = 1.0
    return rate


@njit(cache=True)
def rate_control(rate, rate_sp, ang_acc, dt, frozen, g, integral):
    """PX4 RateControl: torque = P e + I + FF rate_sp - D angular_accel (normalized). g: P[3],
    I[3], D[3], FF[3], integrator limits[3]. The integrator is frozen (landed or saturated),
    its gain shrinks for large errors, and a non-finite step leaves it as it was."""
    out0 = out1 = out2 = 0.0
    for k in range(3):
        e = rate_sp[k] - rate[k]
        o = g[k] * e + integral[k] - g[6 + k] * ang_acc[k] + g[9 + k] * rate_sp[k]
        if k == 0:
            out0 = o
        elif k == 1:
            out1 = o
        else:
            out2 = o
        if not frozen:
            f = e / RATE_ERR_SCALE
            f = max(0.0, 1.0 - f * f)
            v = integral[k] + f * g[3 + k] * e * dt
            if math.isfinite(v):
                lim = g[12 + k]
                integral[k] = -lim if v < -lim else lim if v > lim else v
    return out0, out1, out2


# --------------------------------------------------------------------------- quaternions
# (w, x, y, z), rotating FLU into NWU. min/max are written as Python's builtins behave (the
# first argument wins a tie or a NaN), so the compiled loops keep the plain loops' NaN paths.

@njit(cache=True)
def _min(a, b):
    return b if b < a else a


@njit(cache=True)
def _max(a, b):
    return b if b > a else a


@njit(cache=True)
def _clamp(v, lo, hi):
    return lo if v < lo else hi if v > hi else v


@njit(cache=True)
def q_mul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


@njit(cache=True)
def q_conj(q):
    return (q[0], -q[1], -q[2], -q[3])


@njit(cache=True)
def q_normalized(q):
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


@njit(cache=True)
def q_canonical(q):
    """The representative whose first non-zero component is positive (q and -q are the same
    rotation)."""
    for i in range(4):
        c = q[i]
        if c != 0.0:
            if c > 0.0:
                return q
            return (-q[0], -q[1], -q[2], -q[3])
    return q


@njit(cache=True)
def q_dcm_z(q):
    """Third column of the rotation matrix: body z expressed in the world frame."""
    w, x, y, z = q
    return (2.0 * (w * y + x * z), 2.0 * (y * z - w * x), w * w - x * x - y * y + z * z)


@njit(cache=True)
def q_from_two_vectors(src, dst):
    """Shortest rotation taking direction src to direction dst (PX4 matrix::Quaternion)."""
    cx = src[1] * dst[2] - src[2] * dst[1]
    cy = src[2] * dst[0] - src[0] * dst[2]
    cz = src[0] * dst[1] - src[1] * dst[0]
    dot = src[0] * dst[0] + src[1] * dst[1] + src[2] * dst[2]
    if math.sqrt(cx * cx + cy * cy + cz * cz) < 1e-5 and dot < 0.0:
        a0, a1, a2 = abs(src[0]), abs(src[1]), abs(src[2])
        if a0 < a1:
            axis = (1.0, 0.0, 0.0) if a0 < a2 else (0.0, 0.0, 1.0)
        else:
            axis = (0.0, 1.0, 0.0) if a1 < a2 else (0.0, 0.0, 1.0)
        cx = src[1] * axis[2] - src[2] * axis[1]
        cy = src[2] * axis[0] - src[0] * axis[2]
        cz = src[0] * axis[1] - src[1] * axis[0]
        w = 0.0
    else:
        n2s = src[0] ** 2 + src[1] ** 2 + src[2] ** 2
        n2d = dst[0] ** 2 + dst[1] ** 2 + dst[2] ** 2
        w = dot + math.sqrt(n2s * n2d)
    return q_normalized((w, cx, cy, cz))


@njit(cache=True)
def q_from_dcm_columns(bx, by, bz):
    """Quaternion of the rotation whose matrix has columns bx, by, bz (Shepperd)."""
    r00, r10, r20 = bx
    r01, r11, r21 = by
    r02, r12, r22 = bz
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        q = (0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    elif r00 > r11 and r00 > r22:
        s = math.sqrt(1.0 + r00 - r11 - r22) * 2.0
        q = ((r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s)
    elif r11 > r22:
        s = math.sqrt(1.0 + r11 - r00 - r22) * 2.0
        q = ((r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s)
    else:
        s = math.sqrt(1.0 + r22 - r00 - r11) * 2.0
        q = ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s)
    return q_canonical(q_normalized(q))


@njit(cache=True)
def q_rotate_inverse(q, v):
    """q^-1 v q: a world vector expressed in the body frame."""
    r = q_mul(q_mul(q_conj(q), (0.0, v[0], v[1], v[2])), q)
    return (r[1], r[2], r[3])


@njit(cache=True)
def body_z_yaw_to_quat(body_z, yaw):
    """Attitude with body z (up) along `body_z` and heading `yaw` (PX4 bodyzToAttitude, NWU)."""
    n = math.sqrt(body_z[0] ** 2 + body_z[1] ** 2 + body_z[2] ** 2)
    if not n > 1e-9:
        z0, z1, z2 = 0.0, 0.0, 1.0
    else:
        z0, z1, z2 = body_z[0] / n, body_z[1] / n, body_z[2] / n
    y0, y1, y2 = -math.sin(yaw), math.cos(yaw), 0.0
    b0, b1, b2 = y1 * z2 - y2 * z1, y2 * z0 - y0 * z2, y0 * z1 - y1 * z0
    if z2 < 0.0:
        b0, b1, b2 = -b0, -b1, -b2  # keep the nose forward while inverted
    if abs(z2) < 1e-6:
        b0, b1, b2 = 0.0, 0.0, 1.0  # thrust horizontal: heading undefined
    nb = math.sqrt(b0 ** 2 + b1 ** 2 + b2 ** 2)
    b0, b1, b2 = b0 / nb, b1 / nb, b2 / nb
    by = (z1 * b2 - z2 * b1, z2 * b0 - z0 * b2, z0 * b1 - z1 * b0)
    return q_from_dcm_columns((b0, b1, b2), by, (z0, z1, z2))


# --------------------------------------------------------------------------- attitude loop

AG_P, AG_YAW_WEIGHT, AG_RATE_MAX = 0, 3, 4  # attitude gains: P[3], yaw weight, rate limits[3]
N_AG = 7


@njit(cache=True)
def attitude_control(q, qd, yawspeed_ff, g):
    """PX4 AttitudeControl: reduced-attitude (thrust axis first) error, yaw weighted by
    g[AG_YAW_WEIGHT], rate setpoint = P 2 imag(q_e) plus the yaw-rate feed-forward about world
    up, limited. Returns the FLU body-rate setpoint [rad/s]."""
    qd_red = q_from_two_vectors(q_dcm_z(q), q_dcm_z(qd))
    if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5:
        qd_red = qd
    else:
        qd_red = q_mul(qd_red, q)
    q_mix = q_canonical(q_mul(q_conj(qd_red), qd))
    w0 = _clamp(q_mix[0], -1.0, 1.0)
    w3 = _clamp(q_mix[3], -1.0, 1.0)
    yw = g[AG_YAW_WEIGHT]
    qdw = q_mul(qd_red, (math.cos(yw * math.acos(w0)), 0.0, 0.0, math.sin(yw * math.asin(w3))))
    qe = q_canonical(q_mul(q_conj(q), qdw))
    r0 = 2.0 * qe[1] * g[AG_P]
    r1 = 2.0 * qe[2] * g[AG_P + 1]
    r2 = 2.0 * qe[3] * g[AG_P + 2]
    if math.isfinite(yawspeed_ff) and yawspeed_ff != 0.0:
        zb = q_rotate_inverse(q, (0.0, 0.0, 1.0))
        r0 += zb[0] * yawspeed_ff
        r1 += zb[1] * yawspeed_ff
        r2 += zb[2] * yawspeed_ff
    lim = g[AG_RATE_MAX:AG_RATE_MAX + 3]
    return (_clamp(r0, -lim[0], lim[0]), _clamp(r1, -lim[1], lim[1]), _clamp(r2, -lim[2], lim[2]))


# --------------------------------------------------------------------------- position loop

# position gains: P[3], velocity P[3], I[3], D[3], then the scalars below
PG_POS_P, PG_VEL_P, PG_VEL_I, PG_VEL_D = 0, 3, 6, 9
PG_VEL_XY_MAX, PG_VEL_UP_MAX, PG_VEL_DN_MAX, PG_TILT_MAX = 12, 13, 14, 15
PG_THR_MIN, PG_THR_MAX, PG_THR_XY_MARG, PG_HOVER, PG_G = 16, 17, 18, 19, 20
N_PG = 21
# position memory: velocity integrator [3], last velocity and acceleration setpoints [3] each,
# the velocity error of the last update [3]
PM_VEL_INT, PM_VEL_SP, PM_ACC_SP, PM_VEL_ERR = 0, 3, 6, 9
N_PM = 12


@njit(cache=True)
def limit_tilt(bz, max_angle):
    """The unit vector bz tilted from up by at most max_angle [rad], same heading."""
    angle = _min(math.acos(_clamp(bz[2], -1.0, 1.0)), max_angle)
    r0, r1 = bz[0], bz[1]
    n = math.hypot(r0, r1)
    if n < 1e-7:
        r0, r1, n = 1.0, 0.0, 1.0
    s, c = math.sin(angle), math.cos(angle)
    return (s * r0 / n, s * r1 / n, c)


@njit(cache=True)
def position_control(pos, vel, vel_dot, pos_sp, vel_sp_ff, acc_ff, vel_up_max, vel_dn_max, dt, g, mem):
    """PX4 PositionControl, NWU: P on position -> velocity setpoint (limited), PID on velocity
    -> acceleration setpoint (added to the feed-forward), acceleration -> thrust through the
    hover thrust (MPC_ACC_DECOUPLE), tilt limited, vertical thrust first with a horizontal
    margin, vertical and tracking (Rundqwist) anti-windup. NaN in a setpoint axis: not
    controlled at that level. vel_up_max/vel_dn_max override the gains' limits when finite.
    Returns the normalized thrust vector (its norm is the collective)."""
    grav = g[PG_G]
    vs = mem[PM_VEL_SP:PM_VEL_SP + 3]
    acc = mem[PM_ACC_SP:PM_ACC_SP + 3]
    err = mem[PM_VEL_ERR:PM_VEL_ERR + 3]
    vi = mem[PM_VEL_INT:PM_VEL_INT + 3]
    for k in range(3):
        v = vel_sp_ff[k]
        if not math.isnan(pos_sp[k]):
            vp = (pos_sp[k] - pos[k]) * g[PG_POS_P + k]
            v = vp if math.isnan(v) else v + vp
        vs[k] = v
    if not (math.isnan(vs[0]) or math.isnan(vs[1])):
        n = math.hypot(vs[0], vs[1])
        if n > g[PG_VEL_XY_MAX]:
            vs[0] *= g[PG_VEL_XY_MAX] / n
            vs[1] *= g[PG_VEL_XY_MAX] / n
    up = vel_up_max if math.isfinite(vel_up_max) else g[PG_VEL_UP_MAX]
    dn = vel_dn_max if math.isfinite(vel_dn_max) else g[PG_VEL_DN_MAX]
    if not math.isnan(vs[2]):
        vs[2] = _clamp(vs[2], -dn, up)
    vi[2] = _clamp(vi[2], -grav, grav)
    for k in range(3):
        err[k] = 0.0
        acc[k] = 0.0 if math.isnan(acc_ff[k]) else acc_ff[k]
        if not math.isnan(vs[k]):
            err[k] = vs[k] - vel[k]
            acc[k] += g[PG_VEL_P + k] * err[k] + vi[k] - g[PG_VEL_D + k] * vel_dot[k]
    n = math.sqrt(acc[0] ** 2 + acc[1] ** 2 + grav ** 2)
    bz = limit_tilt((acc[0] / n, acc[1] / n, grav / n), g[PG_TILT_MAX])
    hover, thr_min, thr_max = g[PG_HOVER], g[PG_THR_MIN], g[PG_THR_MAX]
    thr_z = (acc[2] + grav) * (hover / grav)
    collective = _max(thr_z / bz[2], thr_min)
    t0, t1, t2 = bz[0] * collective, bz[1] * collective, bz[2] * collective
    if (t2 <= thr_min and err[2] <= 0.0) or (t2 >= thr_max and err[2] >= 0.0):
        err[2] = 0.0
    xy = math.hypot(t0, t1)
    alloc_xy = _min(xy, g[PG_THR_XY_MARG])
    t2 = _min(t2, math.sqrt(_max(0.0, thr_max ** 2 - alloc_xy ** 2)))
    xy_max_sq = thr_max ** 2 - t2 ** 2
    xy_max = math.sqrt(xy_max_sq) if xy_max_sq > 0.0 else 0.0
    if xy > xy_max:
        t0 *= xy_max / xy
        t1 *= xy_max / xy
    scale = grav / hover
    p0, p1 = t0 * scale, t1 * scale
    if g[PG_VEL_P] > 0.0:
        arw = 2.0 / g[PG_VEL_P]
        if acc[0] ** 2 + acc[1] ** 2 > p0 ** 2 + p1 ** 2:
            err[0] -= arw * (acc[0] - p0)
            err[1] -= arw * (acc[1] - p1)
    for k in range(3):
        if not math.isnan(vs[k]):
            vi[k] += err[k] * g[PG_VEL_I + k] * dt
    return (t0, t1, t2)


def warm() -> None:
    """Load (or compile) every loop now, not at the first control tick of a flight."""
    import numpy as np
    z3 = (0.0, 0.0, 0.0)
    filter_derivatives((0.0,) * 12, 4e-3, 30.0, np.zeros(N_ST))
    rate_control(z3, z3, z3, 4e-3, False, np.zeros(15), np.zeros(3))
    attitude_control((1.0, 0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), 0.0, np.zeros(N_AG))
    g = np.ones(N_PG)
    position_control(z3, z3, z3, z3, z3, z3, 1.0, 1.0, 4e-3, g, np.zeros(N_PM))
    body_z_yaw_to_quat((0.0, 0.0, 1.0), 0.0)
    q_rotate_inverse((1.0, 0.0, 0.0, 0.0), z3)
    q_from_two_vectors((0.0, 0.0, 1.0), (0.0, 0.0, 1.0))
