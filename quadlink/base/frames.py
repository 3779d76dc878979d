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

Latitude/longitude <-> local NED around a reference point (home) is PX4's MapProjection
(azimuthal equidistant, spherical Earth, R = 6 371 000 m): the bundled vehicle encodes its
positions with it and the companion decodes a ground truth with it, so the two agree exactly.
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


EARTH_RADIUS_M = 6371000.0  # PX4 CONSTANTS_RADIUS_OF_EARTH


def local_to_global(north_m: float, east_m: float, lat0_deg: float, lon0_deg: float):
    """(lat, lon) [deg] of a point north/east of (lat0, lon0): PX4's MapProjection reprojection."""
    lat0, lon0 = math.radians(lat0_deg), math.radians(lon0_deg)
    xr, yr = north_m / EARTH_RADIUS_M, east_m / EARTH_RADIUS_M
    c = math.hypot(xr, yr)
    if c < 1e-12:
        return lat0_deg, lon0_deg
    sc, cc = math.sin(c), math.cos(c)
    lat = math.asin(cc * math.sin(lat0) + xr * sc * math.cos(lat0) / c)
    lon = lon0 + math.atan2(yr * sc, c * math.cos(lat0) * cc - xr * math.sin(lat0) * sc)
    return math.degrees(lat), math.degrees(lon)


def global_to_local(lat_deg: float, lon_deg: float, lat0_deg: float, lon0_deg: float):
    """(north, east) [m] of (lat, lon) from (lat0, lon0): PX4's MapProjection projection."""
    lat0, lon0 = math.radians(lat0_deg), math.radians(lon0_deg)
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    cdl = math.cos(lon - lon0)
    arg = max(-1.0, min(1.0, math.sin(lat0) * math.sin(lat) + math.cos(lat0) * math.cos(lat) * cdl))
    c = math.acos(arg)
    k = 1.0 if abs(c) < 1e-12 else c / math.sin(c)
    north = k * (math.cos(lat0) * math.sin(lat) - math.sin(lat0) * math.cos(lat) * cdl) * EARTH_RADIUS_M
    east = k * math.cos(lat) * math.sin(lon - lon0) * EARTH_RADIUS_M
    return north, east


def global_to_ned(lat_deg: float, lon_deg: float, alt_m: float, home: tuple[float, float, float]) -> Vec3:
    """A WGS84 point (deg, deg, m AMSL) as local NED [m] from `home` = (lat, lon, alt AMSL)."""
    n, e = global_to_local(lat_deg, lon_deg, home[0], home[1])
    return (n, e, home[2] - alt_m)
