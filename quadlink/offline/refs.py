"""The reference trajectories of quadlink.base.trajectories, compiled for the offline engine.

`compile_trajectory(traj)` turns a Hover, Circle, Helix, FigureEight, SmoothStep (or one of
them Anchored) into a flat array that the compiled `reference` samples with the same
arithmetic as its `sample(t)`; any other trajectory object gives None and is sampled in
Python beforehand at the control instants (a table). tests/test_engine.py pins each kind.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from controllers import jit
from quadlink.base.trajectories import Anchored, Circle, FigureEight, Helix, Hover, SmoothStep

jit.install()  # before this module's functions are decorated (controllers/jit.py says why)

T_HOVER, T_HELIX, T_FIGURE8, T_STEP, T_TABLE = 0.0, 1.0, 2.0, 3.0, 4.0
# layout: kind, anchored, origin x, y, z, yaw0, then the kind's parameters from P0
P0 = 6


def _base(traj) -> list | None:
    if type(traj) is Hover:
        return [T_HOVER, *map(float, traj.pos_w_m), float(traj.yaw_rad)]
    if type(traj) is Helix:
        return [T_HELIX, traj.radius_m, traj.omega_rad_s, traj.z0_m, traj.climb_m_s, traj.yaw_rad]
    if type(traj) is Circle:  # Circle.sample is Helix(radius, omega, z, 0.0, yaw).sample
        return [T_HELIX, traj.radius_m, traj.omega_rad_s, traj.z_m, 0.0, traj.yaw_rad]
    if type(traj) is FigureEight:
        return [T_FIGURE8, traj.size_m, traj.omega_rad_s, traj.z_m, traj.yaw_rad, traj.yaw_amp_rad,
                traj.yaw_omega_rad_s]
    if type(traj) is SmoothStep:
        wps = [float(v) for w in traj.waypoints_w_m for v in w]
        return [T_STEP, traj.segment_s, traj.dwell_s, traj.yaw_rad, len(traj.waypoints_w_m), *wps]
    return None


def compile_trajectory(traj) -> np.ndarray | None:
    """The array `reference` samples, or None when traj is of another kind."""
    head = [0.0, 0.0, 0.0, 0.0, 0.0]
    if type(traj) is Anchored:
        head = [1.0, *map(float, traj.origin_w_m), float(traj.yaw0_rad)]
        traj = traj.base
    base = _base(traj)
    if base is None:
        return None
    return np.array([base[0], *head, *base[1:]], dtype=np.float64)


def table_trajectory() -> np.ndarray:
    return np.array([T_TABLE, 0.0, 0.0, 0.0, 0.0, 0.0])


def sample_table(traj, times) -> np.ndarray:
    """traj.sample(t) at each t, as rows (pos, vel, acc, yaw, yaw rate, yaw acceleration)."""
    out = np.zeros((len(times), 12))
    for i, t in enumerate(times):
        r = traj.sample(t)
        out[i] = (*r.pos_w_m, *r.vel_w_m_s, *r.acc_w_m_s2, r.yaw_rad, r.yaw_rate_rad_s,
                  r.yaw_acc_rad_s2)
    return out


@njit(cache=True)
def _smoothstep(s):
    if s <= 0.0:
        return 0.0, 0.0, 0.0
    if s >= 1.0:
        return 1.0, 0.0, 0.0
    s2, s3 = s * s, s * s * s
    return (10 * s3 - 15 * s3 * s + 6 * s3 * s2, 30 * s2 - 60 * s3 + 30 * s2 * s2,
            60 * s - 180 * s2 + 120 * s3)


@njit(cache=True)
def _sample(tr, t, o):
    """The base trajectory at t into o[0:12] (jerk is not used by the laws, not computed)."""
    for i in range(12):
        o[i] = 0.0
    kind = tr[0]
    if kind == T_HOVER:
        o[0], o[1], o[2], o[9] = tr[P0], tr[P0 + 1], tr[P0 + 2], tr[P0 + 3]
    elif kind == T_HELIX:
        r, w, z0, climb = tr[P0], tr[P0 + 1], tr[P0 + 2], tr[P0 + 3]
        c, s = math.cos(w * t), math.sin(w * t)
        o[0], o[1], o[2] = r * c, r * s, z0 + climb * t
        o[3], o[4], o[5] = -r * w * s, r * w * c, climb
        o[6], o[7] = -r * w * w * c, -r * w * w * s
        o[9] = tr[P0 + 4]
    elif kind == T_FIGURE8:
        a, w, z = tr[P0], tr[P0 + 1], tr[P0 + 2]
        s1, c1 = math.sin(w * t), math.cos(w * t)
        s2, c2 = math.sin(2 * w * t), math.cos(2 * w * t)
        h = 0.5 * a
        o[0], o[1], o[2] = a * s1, h * s2, z
        o[3], o[4] = a * w * c1, 2 * h * w * c2
        o[6], o[7] = -a * w * w * s1, -4 * h * w * w * s2
        o[9] = tr[P0 + 3]
        ya, yw = tr[P0 + 4], tr[P0 + 5]
        if ya != 0.0:  # the yaw sweep (FigureEight.sample)
            sy = math.sin(yw * t)
            o[9], o[10], o[11] = o[9] + ya * sy, ya * yw * math.cos(yw * t), -ya * yw * yw * sy
    else:  # T_STEP
        seg, dwell, n = tr[P0], tr[P0 + 1], int(tr[P0 + 3])
        o[9] = tr[P0 + 2]
        wp = P0 + 4
        period = seg + dwell
        k = int(t // period) if t > 0 else 0
        if k >= n - 1:
            for i in range(3):
                o[i] = tr[wp + 3 * (n - 1) + i]
            return
        tau = t - k * period - dwell
        s, ds, dds = _smoothstep(tau / seg)
        for i in range(3):
            ai = tr[wp + 3 * k + i]
            di = tr[wp + 3 * (k + 1) + i] - ai
            o[i] = ai + di * s
            o[3 + i] = di * ds / seg
            o[6 + i] = di * dds / seg ** 2


@njit(cache=True)
def reference(tr, table, row, t, inp):
    """The reference at t (the control instant number `row`) into inp[12:24]."""
    o = inp[12:24]
    if tr[0] == T_TABLE:
        for i in range(12):
            o[i] = table[row, i]
        return
    _sample(tr, t, o)
    if tr[1] == 0.0:
        return
    # Anchored: translated and turned about z so that t = 0 sits at the origin, facing yaw0
    r0 = np.zeros(12)
    _sample(tr, 0.0, r0)
    dyaw = tr[5] - r0[9]
    c, s = math.cos(dyaw), math.sin(dyaw)
    rx, ry, rz = o[0] - r0[0], o[1] - r0[1], o[2] - r0[2]
    o[0], o[1], o[2] = tr[2] + (c * rx - s * ry), tr[3] + (s * rx + c * ry), tr[4] + rz
    for b in (3, 6):
        vx, vy = o[b], o[b + 1]
        o[b], o[b + 1] = c * vx - s * vy, s * vx + c * vy
    o[9] = o[9] + dyaw
