"""The one place where frames are converted (docs/paper.md, "Frames").

Controllers and the paper's model use world NWU and body FLU with ZYX Euler angles and
Euler-angle rates. MAVLink uses world NED and body FRD with body rates. Both changes of frame
are a rotation by pi about x, so converting is sign flips only:

    x_ned = x, y_ned = -y, z_ned = -z              (positions, velocities, accelerations)
    roll_ned = phi, pitch_ned = -theta, yaw_ned = -psi
    p_frd = p, q_frd = -q, r_frd = -r              (body rates and body moments)

Body rates relate to Euler rates by omega_B = W(eta) eta_dot with
W = [[1, 0, -s_theta], [0, c_phi, s_phi c_theta], [0, -s_phi, c_phi c_theta]].
MAVLink quaternions are (w, x, y, z) rotating FRD into NED.
"""
from __future__ import annotations

import math

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


def nwu_to_ned(v: Vec3) -> Vec3:
    return (v[0], -v[1], -v[2])


def ned_to_nwu(v: Vec3) -> Vec3:
    return (v[0], -v[1], -v[2])


def flu_to_frd(v: Vec3) -> Vec3:
    return (v[0], -v[1], -v[2])


def frd_to_flu(v: Vec3) -> Vec3:
    return (v[0], -v[1], -v[2])


def euler_nwu_to_ned(e: Vec3) -> Vec3:
    """(phi, theta, psi) in NWU/FLU -> (roll, pitch, yaw) in NED/FRD."""
    return (e[0], -e[1], wrap_pi(-e[2]))


def euler_ned_to_nwu(e: Vec3) -> Vec3:
    return (e[0], -e[1], wrap_pi(-e[2]))


def wrap_pi(a: float) -> float:
    """Angle into [-pi, pi)."""
    if -math.pi <= a < math.pi:
        return a
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def euler_rates_to_body_rates(euler: Vec3, euler_rate: Vec3) -> Vec3:
    """omega_B = W(eta) eta_dot (valid in either convention pair: NWU/FLU or NED/FRD)."""
    phi, th, _ = euler
    dphi, dth, dpsi = euler_rate
    sphi, cphi = math.sin(phi), math.cos(phi)
    sth, cth = math.sin(th), math.cos(th)
    return (dphi - sth * dpsi,
            cphi * dth + sphi * cth * dpsi,
            -sphi * dth + cphi * cth * dpsi)


def body_rates_to_euler_rates(euler: Vec3, rate: Vec3) -> Vec3:
    """eta_dot = W(eta)^-1 omega_B; singular at theta = +-90 deg."""
    phi, th, _ = euler
    p, q, r = rate
    sphi, cphi = math.sin(phi), math.cos(phi)
    cth = math.cos(th)
    tth = math.tan(th)
    return (p + sphi * tth * q + cphi * tth * r,
            cphi * q - sphi * r,
            (sphi * q + cphi * r) / cth)


def euler_to_quat(e: Vec3) -> Quat:
    """ZYX Euler (roll, pitch, yaw) -> quaternion (w, x, y, z), same convention pair."""
    hr, hp, hy = 0.5 * e[0], 0.5 * e[1], 0.5 * e[2]
    cr, sr = math.cos(hr), math.sin(hr)
    cp, sp = math.cos(hp), math.sin(hp)
    cy, sy = math.cos(hy), math.sin(hy)
    return (cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


def quat_to_euler(q: Quat) -> Vec3:
    """Quaternion (w, x, y, z) -> ZYX Euler (roll, pitch, yaw). Normalises first."""
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 0.0:
        raise ValueError("quaternion has zero or non-finite norm")
    w, x, y, z = w / n, x / n, y / n, z / n
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    sp = 2.0 * (w * y - z * x)
    pitch = math.asin(max(-1.0, min(1.0, sp)))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return (roll, pitch, yaw)


def quat_nwu_to_ned(q: Quat) -> Quat:
    """FLU->NWU quaternion to FRD->NED: conjugation by a pi rotation about x."""
    w, x, y, z = q
    return (w, x, -y, -z)


def quat_ned_to_nwu(q: Quat) -> Quat:
    w, x, y, z = q
    return (w, x, -y, -z)


def rotation_matrix(e: Vec3) -> tuple[Vec3, Vec3, Vec3]:
    """R = Rz(psi) Ry(theta) Rx(phi) (paper eq. 1), body -> world, rows of the matrix."""
    phi, th, psi = e
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(th), math.sin(th)
    cp, sp = math.cos(psi), math.sin(psi)
    return ((ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp),
            (ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp),
            (-st, sf * ct, cf * ct))
