"""The vehicle's compiled inner loops (sim_bridge.inner_kernel: derivative filters, rate PID,
quaternion attitude loop, position/velocity cascade, quaternion helpers) against the plain
formulas they replaced, over thousands of random inputs and sequences: the rate loop and
filters the same floats, the attitude and position loops within 1e-9."""
from __future__ import annotations

import math
import random

import numpy as np

from quadlink.base import frames
from sim_bridge import inner_kernel as IK
from sim_bridge.inner import AttitudeControl, InnerGains, PositionControl, PositionDemand, RateControl
from sim_bridge.inner import (body_z_yaw_to_quat as c_body_z_yaw_to_quat, q_canonical as c_q_canonical,
                              q_from_dcm_columns as c_q_from_dcm_columns,
                              q_from_two_vectors as c_q_from_two_vectors, q_mul as c_q_mul,
                              q_rotate_inverse as c_q_rotate_inverse)

NAN = math.nan
NAN3 = (NAN, NAN, NAN)
ZERO3 = (0.0, 0.0, 0.0)
TOL = 1e-9


def close(got, want) -> bool:
    """Same length, and each value within TOL of the plain one (NaN where it is NaN)."""
    got, want = tuple(got), tuple(want)
    return len(got) == len(want) and all(
        (math.isnan(g) and math.isnan(w)) or abs(g - w) <= TOL for g, w in zip(got, want))


class PlainDerivatives:
    def __init__(self):
        self.prev_rate = self.prev_vel = None
        self.ang_acc = self.vel_dot = (0.0, 0.0, 0.0)

    def update(self, x, dt, fc):
        rate = frames.euler_rates_to_body_rates((x[6], x[7], x[8]), (x[9], x[10], x[11]))
        vel = (x[3], x[4], x[5])
        a = 1.0 if fc <= 0.0 else dt / (dt + 1.0 / (2.0 * math.pi * fc))
        if self.prev_rate is not None:
            self.ang_acc = tuple(f + a * ((r - p) / dt - f) for f, r, p in zip(self.ang_acc, rate, self.prev_rate))
        self.prev_rate = rate
        av = dt / (dt + 1.0 / (2.0 * math.pi * 5.0))
        if self.prev_vel is not None:
            self.vel_dot = tuple(f + av * ((v - p) / dt - f) for f, v, p in zip(self.vel_dot, vel, self.prev_vel))
        self.prev_vel = vel
        return rate


def plain_rate(p, i, d, ff, lim, integral, rate, sp, acc, dt, frozen):
    out = []
    for k in range(3):
        e = sp[k] - rate[k]
        out.append(p[k] * e + integral[k] - d[k] * acc[k] + ff[k] * sp[k])
        if not frozen:
            f = e / math.radians(400.0)
            f = max(0.0, 1.0 - f * f)
            v = integral[k] + f * i[k] * e * dt
            if math.isfinite(v):
                integral[k] = min(max(v, -lim[k]), lim[k])
    return tuple(out)


def test_compiled_derivative_filters_equal_the_plain_ones():
    rng = random.Random(3)
    plain, st = PlainDerivatives(), np.zeros(IK.N_ST)
    for k in range(2000):
        x = tuple(rng.uniform(-2, 2) for _ in range(12))
        dt = rng.choice((4e-3, 1e-3, 1e-4))
        fc = rng.choice((30.0, 0.0, 80.0))
        assert IK.filter_derivatives(x, dt, fc, st) == plain.update(x, dt, fc), k
        assert tuple(st[IK.ST_ANG_ACC:IK.ST_ANG_ACC + 3]) == plain.ang_acc, k
        assert tuple(st[IK.ST_VEL_DOT:IK.ST_VEL_DOT + 3]) == plain.vel_dot, k


def test_compiled_rate_loop_equals_the_plain_one_with_its_integrator():
    rng = random.Random(5)
    gains = ((0.15, 0.15, 0.6), (0.2, 0.2, 0.2), (0.003, 0.003, 0.0), (0.0, 0.1, 0.0), (0.3, 0.3, 0.1))
    rc = RateControl()
    rc.set_gains(*gains)
    integral = [0.0, 0.0, 0.0]
    moved = False
    for k in range(3000):
        rate = tuple(rng.uniform(-3, 3) for _ in range(3))
        sp = tuple(rng.uniform(-8, 8) for _ in range(3))
        acc = tuple(rng.uniform(-50, 50) for _ in range(3))
        if k % 97 == 0:
            sp = (math.nan, 0.0, 1e308)
        landed, saturated = rng.random() < 0.1, rng.random() < 0.1
        got = rc.update(rate, sp, acc, 4e-3, landed, saturated)
        want = plain_rate(*gains, integral, rate, sp, acc, 4e-3, landed or saturated)
        assert repr(got) == repr(want), k
        assert rc.integral == integral, k
        moved |= any(integral)
    assert moved  # the integrator ran, not only the frozen branch


# --------------------------------------------------------------------------- plain forms
# The attitude and position loops and their quaternion helpers as plain Python floats.

def q_mul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def q_conj(q):
    return (q[0], -q[1], -q[2], -q[3])


def q_normalized(q):
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def q_canonical(q):
    """The representative with w >= 0 (q and -q are the same rotation)."""
    for c in q:
        if c != 0.0:
            return q if c > 0.0 else (-q[0], -q[1], -q[2], -q[3])
    return q


def q_dcm_z(q):
    """Third column of the rotation matrix: body z expressed in the world frame."""
    w, x, y, z = q
    return (2.0 * (w * y + x * z), 2.0 * (y * z - w * x), w * w - x * x - y * y + z * z)


def q_from_two_vectors(src, dst):
    """Shortest rotation taking direction src to direction dst (PX4 matrix::Quaternion)."""
    cx = src[1] * dst[2] - src[2] * dst[1]
    cy = src[2] * dst[0] - src[0] * dst[2]
    cz = src[0] * dst[1] - src[1] * dst[0]
    dot = src[0] * dst[0] + src[1] * dst[1] + src[2] * dst[2]
    if math.sqrt(cx * cx + cy * cy + cz * cz) < 1e-5 and dot < 0.0:
        a = (abs(src[0]), abs(src[1]), abs(src[2]))
        if a[0] < a[1]:
            axis = (1.0, 0.0, 0.0) if a[0] < a[2] else (0.0, 0.0, 1.0)
        else:
            axis = (0.0, 1.0, 0.0) if a[1] < a[2] else (0.0, 0.0, 1.0)
        cx = src[1] * axis[2] - src[2] * axis[1]
        cy = src[2] * axis[0] - src[0] * axis[2]
        cz = src[0] * axis[1] - src[1] * axis[0]
        w = 0.0
    else:
        n2s = src[0] ** 2 + src[1] ** 2 + src[2] ** 2
        n2d = dst[0] ** 2 + dst[1] ** 2 + dst[2] ** 2
        w = dot + math.sqrt(n2s * n2d)
    return q_normalized((w, cx, cy, cz))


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


def q_rotate_inverse(q, v):
    """q^-1 v q: a world vector expressed in the body frame."""
    r = q_mul(q_mul(q_conj(q), (0.0, v[0], v[1], v[2])), q)
    return (r[1], r[2], r[3])


def body_z_yaw_to_quat(body_z, yaw):
    """Attitude with body z (up) along `body_z` and heading `yaw` (PX4 bodyzToAttitude, NWU)."""
    n = math.sqrt(body_z[0] ** 2 + body_z[1] ** 2 + body_z[2] ** 2)
    if not n > 1e-9:
        body_z = (0.0, 0.0, 1.0)
    else:
        body_z = (body_z[0] / n, body_z[1] / n, body_z[2] / n)
    yc = (-math.sin(yaw), math.cos(yaw), 0.0)
    bx = (yc[1] * body_z[2] - yc[2] * body_z[1],
          yc[2] * body_z[0] - yc[0] * body_z[2],
          yc[0] * body_z[1] - yc[1] * body_z[0])
    if body_z[2] < 0.0:
        bx = (-bx[0], -bx[1], -bx[2])  # keep the nose forward while inverted
    if abs(body_z[2]) < 1e-6:
        bx = (0.0, 0.0, 1.0)  # thrust horizontal: heading undefined
    nb = math.sqrt(bx[0] ** 2 + bx[1] ** 2 + bx[2] ** 2)
    bx = (bx[0] / nb, bx[1] / nb, bx[2] / nb)
    by = (body_z[1] * bx[2] - body_z[2] * bx[1],
          body_z[2] * bx[0] - body_z[0] * bx[2],
          body_z[0] * bx[1] - body_z[1] * bx[0])
    return q_from_dcm_columns(bx, by, body_z)


def _clamp(v, lo, hi):
    return lo if v < lo else hi if v > hi else v


def _limit_tilt(bz, max_angle):
    dot = _clamp(bz[2], -1.0, 1.0)
    angle = min(math.acos(dot), max_angle)
    rej = (bz[0], bz[1], 0.0)
    n = math.hypot(rej[0], rej[1])
    if n < 1e-7:
        rej, n = (1.0, 0.0, 0.0), 1.0
    s, c = math.sin(angle), math.cos(angle)
    return (s * rej[0] / n, s * rej[1] / n, c)


class PlainAttitude:
    """The attitude loop as plain Python (PX4 AttitudeControl)."""

    def __init__(self):
        self.p = (6.5, 6.5, 2.8)
        self.yaw_weight = 0.4
        self.rate_limit = (math.radians(220.0),) * 3

    def set_gains(self, p, yaw_weight, rate_limit):
        self.p, self.rate_limit = p, rate_limit
        self.yaw_weight = yaw_weight if p[2] > 0.0 else 0.0

    def update(self, q, qd, yawspeed_ff):
        ez = q_dcm_z(q)
        ezd = q_dcm_z(qd)
        qd_red = q_from_two_vectors(ez, ezd)
        if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5:
            qd_red = qd
        else:
            qd_red = q_mul(qd_red, q)
        q_mix = q_canonical(q_mul(q_conj(qd_red), qd))
        w0 = _clamp(q_mix[0], -1.0, 1.0)
        w3 = _clamp(q_mix[3], -1.0, 1.0)
        yw = self.yaw_weight
        qd = q_mul(qd_red, (math.cos(yw * math.acos(w0)), 0.0, 0.0, math.sin(yw * math.asin(w3))))
        qe = q_canonical(q_mul(q_conj(q), qd))
        rate = [2.0 * qe[1] * self.p[0], 2.0 * qe[2] * self.p[1], 2.0 * qe[3] * self.p[2]]
        if math.isfinite(yawspeed_ff) and yawspeed_ff != 0.0:
            zb = q_rotate_inverse(q, (0.0, 0.0, 1.0))
            for k in range(3):
                rate[k] += zb[k] * yawspeed_ff
        return tuple(_clamp(rate[k], -self.rate_limit[k], self.rate_limit[k]) for k in range(3))


class PlainPosition:
    """The position loop as plain Python (PX4 PositionControl)."""

    def __init__(self, hover_thrust, g):
        self.hover = hover_thrust
        self.g = g
        self.set_gains(InnerGains())
        self.reset()

    def set_gains(self, gn):
        self.pos_p = (gn.mpc_xy_p, gn.mpc_xy_p, gn.mpc_z_p)
        self.vel_p = (gn.mpc_xy_vel_p_acc, gn.mpc_xy_vel_p_acc, gn.mpc_z_vel_p_acc)
        self.vel_i = (gn.mpc_xy_vel_i_acc, gn.mpc_xy_vel_i_acc, gn.mpc_z_vel_i_acc)
        self.vel_d = (gn.mpc_xy_vel_d_acc, gn.mpc_xy_vel_d_acc, gn.mpc_z_vel_d_acc)
        self.vel_xy_max = gn.mpc_xy_vel_max
        self.vel_up_max = gn.mpc_z_vel_max_up
        self.vel_dn_max = gn.mpc_z_vel_max_dn
        self.tilt_max = math.radians(gn.mpc_tiltmax_air)
        self.thr_min = gn.mpc_thr_min
        self.thr_max = gn.mpc_thr_max
        self.thr_xy_marg = gn.mpc_thr_xy_marg

    def reset(self):
        self.vel_int = [0.0, 0.0, 0.0]
        self.vel_sp = NAN3
        self.acc_sp = ZERO3

    def update(self, pos, vel, vel_dot, d, dt):
        """Returns the normalized thrust vector in NWU (its norm is the collective thrust)."""
        # position P -> velocity setpoint (NaN where neither position nor velocity is set)
        vel_sp = list(d.vel_nwu_m_s)
        for k in range(3):
            if not math.isnan(d.pos_nwu_m[k]):
                vp = (d.pos_nwu_m[k] - pos[k]) * self.pos_p[k]
                vel_sp[k] = vp if math.isnan(vel_sp[k]) else vel_sp[k] + vp
        if not (math.isnan(vel_sp[0]) or math.isnan(vel_sp[1])):
            n = math.hypot(vel_sp[0], vel_sp[1])
            if n > self.vel_xy_max:
                vel_sp[0] *= self.vel_xy_max / n
                vel_sp[1] *= self.vel_xy_max / n
        up = d.vel_up_max_m_s if math.isfinite(d.vel_up_max_m_s) else self.vel_up_max
        dn = d.vel_dn_max_m_s if math.isfinite(d.vel_dn_max_m_s) else self.vel_dn_max
        if not math.isnan(vel_sp[2]):
            vel_sp[2] = _clamp(vel_sp[2], -dn, up)
        # velocity PID -> acceleration setpoint (adds to the acceleration feed-forward)
        self.vel_int[2] = _clamp(self.vel_int[2], -self.g, self.g)
        vel_err = [0.0, 0.0, 0.0]
        acc_sp = [0.0 if math.isnan(a) else a for a in d.acc_nwu_m_s2]
        for k in range(3):
            if not math.isnan(vel_sp[k]):
                vel_err[k] = vel_sp[k] - vel[k]
                acc_sp[k] += self.vel_p[k] * vel_err[k] + self.vel_int[k] - self.vel_d[k] * vel_dot[k]
        # acceleration -> thrust (horizontal/vertical decoupled, as MPC_ACC_DECOUPLE=1)
        bz = (acc_sp[0], acc_sp[1], self.g)
        n = math.sqrt(bz[0] ** 2 + bz[1] ** 2 + bz[2] ** 2)
        bz = (bz[0] / n, bz[1] / n, bz[2] / n)
        bz = _limit_tilt(bz, self.tilt_max)
        thr_z = (acc_sp[2] + self.g) * (self.hover / self.g)
        collective = max(thr_z / bz[2], self.thr_min)
        thr = [bz[0] * collective, bz[1] * collective, bz[2] * collective]
        # vertical anti-windup
        if (thr[2] <= self.thr_min and vel_err[2] <= 0.0) or (thr[2] >= self.thr_max and vel_err[2] >= 0.0):
            vel_err[2] = 0.0
        # prioritise vertical thrust, keep a horizontal margin
        xy = math.hypot(thr[0], thr[1])
        alloc_xy = min(xy, self.thr_xy_marg)
        thr[2] = min(thr[2], math.sqrt(max(0.0, self.thr_max ** 2 - alloc_xy ** 2)))
        xy_max_sq = self.thr_max ** 2 - thr[2] ** 2
        xy_max = math.sqrt(xy_max_sq) if xy_max_sq > 0.0 else 0.0
        if xy > xy_max:
            thr[0] *= xy_max / xy
            thr[1] *= xy_max / xy
        # horizontal tracking anti-windup (Rundqwist)
        scale = self.g / self.hover
        prod = (thr[0] * scale, thr[1] * scale)
        if self.vel_p[0] > 0.0:
            arw = 2.0 / self.vel_p[0]
            if acc_sp[0] ** 2 + acc_sp[1] ** 2 > prod[0] ** 2 + prod[1] ** 2:
                vel_err[0] -= arw * (acc_sp[0] - prod[0])
                vel_err[1] -= arw * (acc_sp[1] - prod[1])
        for k in range(3):
            if not math.isnan(vel_sp[k]):
                self.vel_int[k] += vel_err[k] * self.vel_i[k] * dt
        self.vel_sp = tuple(vel_sp)
        self.acc_sp = tuple(acc_sp)
        return (thr[0], thr[1], thr[2])


def rand_quat(rng):
    q = tuple(rng.gauss(0.0, 1.0) for _ in range(4))
    n = math.sqrt(sum(c * c for c in q))
    return tuple(c / n for c in q)


def rand_unit(rng):
    v = tuple(rng.gauss(0.0, 1.0) for _ in range(3))
    n = math.sqrt(sum(c * c for c in v))
    return tuple(c / n for c in v)


def test_compiled_quaternion_helpers_equal_the_plain_ones():
    rng = random.Random(11)
    special = [(0.0, 0.0, 1.0), (0.0, 0.0, -1.0), (1.0, 0.0, 0.0), (0.0, 1.0, 1e-8), (0.0, 0.0, 0.0)]
    for k in range(3000):
        a, b = rand_quat(rng), rand_quat(rng)
        assert close(c_q_mul(a, b), q_mul(a, b)), k
        assert close(c_q_canonical(a), q_canonical(a)), k
        v = rand_unit(rng)
        assert close(c_q_rotate_inverse(a, v), q_rotate_inverse(a, v)), k
        src = rand_unit(rng)
        dst = special[k % 5] if k % 3 == 0 else (-src[0], -src[1], -src[2]) if k % 3 == 1 else rand_unit(rng)
        if dst == (0.0, 0.0, 0.0):
            dst = rand_unit(rng)
        assert close(c_q_from_two_vectors(src, dst), q_from_two_vectors(src, dst)), (k, src, dst)
        bz = special[k % 5] if k % 4 == 0 else tuple(c * rng.uniform(0.1, 3.0) for c in rand_unit(rng))
        yaw = rng.uniform(-4.0, 4.0)
        assert close(c_body_z_yaw_to_quat(bz, yaw), body_z_yaw_to_quat(bz, yaw)), (k, bz, yaw)
        m = frames.rotation_matrix((rng.uniform(-3, 3), rng.uniform(-1.5, 1.5), rng.uniform(-3, 3)))
        cols = [tuple(m[i][j] for i in range(3)) for j in range(3)]
        assert close(c_q_from_dcm_columns(*cols), q_from_dcm_columns(*cols)), k
    assert c_q_canonical((0.0, -0.6, 0.8, 0.0)) == (0.0, 0.6, -0.8, 0.0)


def test_compiled_attitude_loop_equals_the_plain_one():
    rng = random.Random(7)
    compiled, plain = AttitudeControl(), PlainAttitude()
    for k in range(4000):
        if k % 500 == 0:  # gains, a zero yaw P among them (its yaw weight then drops to 0)
            gains = ((rng.uniform(0, 12), rng.uniform(0, 12), 0.0 if k == 1000 else rng.uniform(0, 6)),
                     rng.uniform(0, 1), tuple(math.radians(rng.uniform(30, 900)) for _ in range(3)))
            compiled.set_gains(*gains)
            plain.set_gains(*gains)
        q = rand_quat(rng)
        # near targets as in flight, far ones and the flipped thrust axis (the reduced branch)
        qd = (rand_quat(rng) if k % 3 == 0 else (-q[0], q[2], -q[1], q[3]) if k % 7 == 0
              else q_normalized(tuple(c + rng.gauss(0, 0.1) for c in q)))
        yff = (0.0, NAN, rng.uniform(-3, 3))[k % 3]
        got, want = compiled.update(q, qd, yff), plain.update(q, qd, yff)
        assert close(got, want), (k, q, qd, yff, got, want)


def rand_axes(rng, scale):
    return tuple(NAN if rng.random() < 0.25 else rng.uniform(-scale, scale) for _ in range(3))


def test_compiled_position_loop_equals_the_plain_one_with_its_integrator():
    rng = random.Random(9)
    compiled, plain = PositionControl(0.45, 9.81), PlainPosition(0.45, 9.81)
    hits = {"tilt": 0, "xy_sat": 0, "thr_min": 0}
    for k in range(4000):
        if k % 400 == 0:
            gn = InnerGains(mpc_xy_p=rng.uniform(0, 3), mpc_z_p=rng.uniform(0, 3),
                            mpc_xy_vel_p_acc=0.0 if k == 800 else rng.uniform(0, 6),
                            mpc_xy_vel_i_acc=rng.uniform(0, 3), mpc_xy_vel_d_acc=rng.uniform(0, 0.5),
                            mpc_z_vel_p_acc=rng.uniform(0, 8), mpc_z_vel_i_acc=rng.uniform(0, 4),
                            mpc_xy_vel_max=rng.uniform(0.5, 10), mpc_tiltmax_air=rng.uniform(10, 70),
                            mpc_thr_min=rng.uniform(0, 0.3), mpc_thr_max=rng.uniform(0.6, 1.0),
                            mpc_thr_xy_marg=rng.uniform(0, 0.5))
            compiled.set_gains(gn)
            plain.set_gains(gn)
        if k % 100 == 0:
            compiled.reset()
            plain.reset()
        pos = tuple(rng.uniform(-30, 30) for _ in range(3))
        vel = tuple(rng.uniform(-6, 6) for _ in range(3))
        vdot = tuple(rng.uniform(-5, 5) for _ in range(3))
        d = PositionDemand(pos_nwu_m=rand_axes(rng, 30), vel_nwu_m_s=rand_axes(rng, 8),
                           acc_nwu_m_s2=rand_axes(rng, 6),
                           vel_up_max_m_s=rng.choice((NAN, rng.uniform(0.2, 4))),
                           vel_dn_max_m_s=rng.choice((NAN, rng.uniform(0.2, 3))))
        dt = rng.choice((0.004, 0.001, 0.02))
        got, want = compiled.update(pos, vel, vdot, d, dt), plain.update(pos, vel, vdot, d, dt)
        assert close(got, want), (k, got, want)
        assert close(compiled.vel_int, plain.vel_int), k
        assert close(compiled.vel_sp, plain.vel_sp) and close(compiled.acc_sp, plain.acc_sp), k
        tilt = math.acos(max(-1.0, min(1.0, want[2] / math.sqrt(sum(c * c for c in want)))))
        hits["tilt"] += tilt > math.radians(gn.mpc_tiltmax_air) - 1e-6
        hits["xy_sat"] += math.hypot(want[0], want[1]) ** 2 + want[2] ** 2 >= gn.mpc_thr_max ** 2 - 1e-9
        hits["thr_min"] += want[2] <= gn.mpc_thr_min + 1e-12
    assert all(v > 20 for v in hits.values()), hits  # the limits' branches ran, not only the middle
