"""The vehicle's physics compiled once (numba, cache=True) for both of its callers: `Physics`
(the MAVLink vehicle, one step per call) and the compiled offline flight loop
(quadlink.offline.engine, every step of a flight in one call).

    vehicle_block(p)   the model's constants as a flat array (V_*), folded as make_rk4 always did
    mix(...)           rotor mixing with per-rotor clipping (mixer.py documents it)
    rk4(...)           one classical RK4 step of the paper's model (dynamics.py documents it)
    disturbance(...)   a disturbance compiled to sine terms and gusts (disturbances.compile_table)
    wind3(...)         the wind, compiled the same way, at the three instants of an RK4 step
    physics_step(...)  RK4 + ground contact + crash detection on the physics state array (S_*)

The plain-Python model (`dynamics.derivative`, `dynamics.rk4_step`, `mixer.rotor_speeds_sq`,
`mixer.forces_from_speeds_sq`) stays as the reference the tests pin these to.
"""
from __future__ import annotations

import math
from math import cos, sin, sqrt

import numpy as np
from numba import njit

from .params import VehicleParams

(V_G, V_KFX, V_KFY, V_KFZ, V_IM, V_IIX, V_IIY, V_IIZ, V_C1, V_C2, V_C3, V_J1, V_J2, V_KA1, V_KA2,
 V_KA3, V_ABS, V_KP, V_KL, V_CD, V_TOP, V_WEIGHT, V_COS_FLIP, V_CRASH_SPEED, V_CRASH_TILT) = range(25)
N_VEHICLE = 25

# physics state: x[12], t, landed, crash code, crash t, crash value, applied (u1..u4, omega_r), saturated
S_X, S_T, S_LANDED, S_CRASH, S_CRASH_T, S_CRASH_V, S_U, S_SAT = 0, 12, 13, 14, 15, 16, 17, 22
N_STATE = 23
N_WORK = 36  # scratch of rk4 and physics_step
# what rk4 and physics_step are given over a step: the disturbance d(t) at t, t + h/2, t + h
# (6 each, D_DIST) then the wind w(t) [m/s, NWU] at the same instants (6 each, x y z used, D_WIND)
D_DIST, D_WIND = 0, 18
N_D = 36
CRASH_NONE, CRASH_NONFINITE, CRASH_SPEED, CRASH_TILT, CRASH_FLIP = 0, 1, 2, 3, 4


def vehicle_block(p: VehicleParams) -> np.ndarray:
    m = p.mass_kg
    ix, iy, iz, jr = p.ixx_kg_m2, p.iyy_kg_m2, p.izz_kg_m2, p.jr_kg_m2
    return np.array([
        p.g_m_s2, p.kfx_n_s_m / m, p.kfy_n_s_m / m, p.kfz_n_s_m / m, 1.0 / m, 1.0 / ix, 1.0 / iy,
        1.0 / iz, (iy - iz) / ix, (iz - ix) / iy, (ix - iy) / iz, jr / ix, jr / iy,
        p.kax_nm_s2 / ix, p.kay_nm_s2 / iy, p.kaz_nm_s2 / iz, 1.0 if p.angular_drag == "abs" else 0.0,
        p.kp_n_s2, p.kp_n_s2 * p.arm_m, p.cd_nm_s2, p.rotor_speed_max_rad_s ** 2, m * p.g_m_s2,
        math.cos(p.flip_tilt_rad), p.crash_speed_m_s, p.crash_tilt_rad], dtype=np.float64)


@njit(cache=True)
def mix(u1, u2, u3, u4, kp, kl, cd, top):
    """Command -> what the rotors give: (u1, u2, u3, u4, omega_r, saturated)."""
    a = u1 / kp
    b = u2 / kl
    c = u3 / kl
    dd = u4 / cd
    s24 = 0.5 * (a + dd)
    s13 = 0.5 * (a - dd)
    w1 = 0.5 * (s13 - c)
    w2 = 0.5 * (s24 - b)
    w3 = 0.5 * (s13 + c)
    w4 = 0.5 * (s24 + b)
    sat = False
    if w1 < 0.0 or w1 > top:
        w1 = 0.0 if w1 < 0.0 else top
        sat = True
    if w2 < 0.0 or w2 > top:
        w2 = 0.0 if w2 < 0.0 else top
        sat = True
    if w3 < 0.0 or w3 > top:
        w3 = 0.0 if w3 < 0.0 else top
        sat = True
    if w4 < 0.0 or w4 > top:
        w4 = 0.0 if w4 < 0.0 else top
        sat = True
    wr = sqrt(w1) - sqrt(w2) + sqrt(w3) - sqrt(w4)
    return (kp * (w1 + w2 + w3 + w4), kl * (w4 - w2), kl * (w3 - w1),
            cd * (w2 + w4 - w1 - w3), wr, sat)


@njit(cache=True)
def set_command(ps, P, u1, u2, u3, u4):
    """Hold (u1..u4) from now on: the mixed, clipped result goes into the physics state."""
    a1, a2, a3, a4, wr, sat = mix(u1, u2, u3, u4, P[V_KP], P[V_KL], P[V_CD], P[V_TOP])
    ps[S_U] = a1
    ps[S_U + 1] = a2
    ps[S_U + 2] = a3
    ps[S_U + 3] = a4
    ps[S_U + 4] = wr
    ps[S_SAT] = 1.0 if sat else 0.0


@njit(cache=True)
def _acc(P, vx, vy, vz, phi, th, psi, dphi, dth, dpsi, a, b2, b3, b4, jw1, jw2, d, o, out):
    # a = u1/m, b_j = u_j/I_j, jw_j = Jr wr / I_j (fixed over the step); d[o:o+6] the disturbance,
    # d[D_WIND+o:D_WIND+o+3] the wind: drag acts on the airspeed v - w (with w = 0 the paper's
    # -kf v exactly: v - 0.0 is v)
    cf, sf = cos(phi), sin(phi)
    ct, st = cos(th), sin(th)
    cp, sp = cos(psi), sin(psi)
    stcf = st * cf
    if P[V_ABS] != 0.0:
        wf, wt, wp = dphi * abs(dphi), dth * abs(dth), dpsi * abs(dpsi)
    else:  # the print's k q_dot^2, kept for reproduction
        wf, wt, wp = dphi * dphi, dth * dth, dpsi * dpsi
    w = D_WIND + o
    out[0] = a * (cp * stcf + sp * sf) - P[V_KFX] * (vx - d[w]) + d[o]
    out[1] = a * (sp * stcf - cp * sf) - P[V_KFY] * (vy - d[w + 1]) + d[o + 1]
    out[2] = a * (ct * cf) - P[V_G] - P[V_KFZ] * (vz - d[w + 2]) + d[o + 2]
    out[3] = dth * (P[V_C1] * dpsi - jw1) - P[V_KA1] * wf + b2 + d[o + 3]
    out[4] = dphi * (P[V_C2] * dpsi + jw2) - P[V_KA2] * wt + b3 + d[o + 4]
    out[5] = P[V_C3] * dphi * dth - P[V_KA3] * wp + b4 + d[o + 5]


@njit(cache=True)
def rk4(x, u, h, d, P, xo):
    """One RK4 step of x with u = (u1..u4, omega_r) held; d[0:6], d[6:12], d[12:18] the
    disturbance at t, t + h/2, t + h, d[18:36] the wind at the same instants. Result in
    xo[0:12] (xo[12:36] is scratch). Positions and angles, whose derivatives are state, as x0 + h v0 + h^2/6 (a1 + a2 + a3) (the same scheme, fewer operations)."""
    x0, y0, z0, vx, vy, vz, f0, t0, s0, df, dt_, ds = (x[0], x[1], x[2], x[3], x[4], x[5], x[6],
                                                       x[7], x[8], x[9], x[10], x[11])
    a, b2, b3, b4 = u[0] * P[V_IM], u[1] * P[V_IIX], u[2] * P[V_IIY], u[3] * P[V_IIZ]
    jw1, jw2 = P[V_J1] * u[4], P[V_J2] * u[4]
    hh = 0.5 * h
    k1, k2, k3, k4 = xo[12:18], xo[18:24], xo[24:30], xo[30:36]
    _acc(P, vx, vy, vz, f0, t0, s0, df, dt_, ds, a, b2, b3, b4, jw1, jw2, d, 0, k1)
    f2, t2, s2 = f0 + hh * df, t0 + hh * dt_, s0 + hh * ds
    df2, dt2, ds2 = df + hh * k1[3], dt_ + hh * k1[4], ds + hh * k1[5]
    _acc(P, vx + hh * k1[0], vy + hh * k1[1], vz + hh * k1[2], f2, t2, s2, df2, dt2, ds2,
         a, b2, b3, b4, jw1, jw2, d, 6, k2)
    f3, t3, s3 = f0 + hh * df2, t0 + hh * dt2, s0 + hh * ds2
    df3, dt3, ds3 = df + hh * k2[3], dt_ + hh * k2[4], ds + hh * k2[5]
    _acc(P, vx + hh * k2[0], vy + hh * k2[1], vz + hh * k2[2], f3, t3, s3, df3, dt3, ds3,
         a, b2, b3, b4, jw1, jw2, d, 6, k3)
    f4, t4, s4 = f0 + h * df3, t0 + h * dt3, s0 + h * ds3
    df4, dt4, ds4 = df + h * k3[3], dt_ + h * k3[4], ds + h * k3[5]
    _acc(P, vx + h * k3[0], vy + h * k3[1], vz + h * k3[2], f4, t4, s4, df4, dt4, ds4,
         a, b2, b3, b4, jw1, jw2, d, 12, k4)
    h6 = h / 6.0
    hh6 = h * h6
    for i in range(6):
        a23 = k2[i] + k3[i]
        a123 = k1[i] + a23
        xo[i + 3 if i < 3 else i + 6] = x[i + 3 if i < 3 else i + 6] + h6 * (a123 + a23 + k4[i])
        xo[i if i < 3 else i + 3] = x[i if i < 3 else i + 3] + h * x[i + 3 if i < 3 else i + 6] + hh6 * a123


@njit(cache=True)
def disturbance(t, parts, idx, terms, out, o):
    """Sum of the compiled parts at t into out[o:o+6]. parts rows: (kind, value/offset[6],
    t_start, t_end), kind 0 = offset plus sines, 1 = gust; idx[6 * part + axis] .. idx[... + 1]
    the rows (amp, omega, phase) of terms for that axis."""
    for i in range(6):
        out[o + i] = 0.0
    for p in range(parts.shape[0]):
        if parts[p, 0] == 1.0:
            if parts[p, 7] <= t < parts[p, 8]:
                for i in range(6):
                    out[o + i] += parts[p, 1 + i]
            else:
                for i in range(6):
                    out[o + i] += 0.0
            continue
        for i in range(6):
            v = parts[p, 1 + i]
            for j in range(idx[6 * p + i], idx[6 * p + i + 1]):
                v += terms[j, 0] * math.sin(terms[j, 1] * t + terms[j, 2])
            out[o + i] += v


@njit(cache=True)
def disturbance3(t, h, t0, parts, idx, terms, d):
    """The disturbance at t, t + h/2 and t + h (clock offset t0) into d[0:18]."""
    disturbance(t + t0, parts, idx, terms, d, 0)
    disturbance(t + 0.5 * h + t0, parts, idx, terms, d, 6)
    disturbance(t + h + t0, parts, idx, terms, d, 12)


@njit(cache=True)
def wind3(t, h, t0, parts, idx, terms, d):
    """The wind at t, t + h/2 and t + h (clock offset t0) into d[D_WIND:N_D]."""
    disturbance(t + t0, parts, idx, terms, d, D_WIND)
    disturbance(t + 0.5 * h + t0, parts, idx, terms, d, D_WIND + 6)
    disturbance(t + h + t0, parts, idx, terms, d, D_WIND + 12)


@njit(cache=True)
def tilt_rad(phi, theta):
    c = cos(phi) * cos(theta)
    return math.acos(max(-1.0, min(1.0, c)))


@njit(cache=True)
def physics_step(ps, P, d, dt, xo):
    """Advance the physics state ps by dt with d[0:N_D] the disturbance and the wind over the
    step (zeros for none); xo[0:36] is scratch. Ground: a landed vehicle whose thrust does not exceed its weight rests level;
    a touchdown too fast or too tilted, a flip in flight or a non-finite state is a crash,
    after which the state freezes and only the clock runs."""
    if ps[S_CRASH] != 0.0:
        ps[S_T] += dt
        return
    if ps[S_LANDED] != 0.0 and ps[S_U] <= P[V_WEIGHT]:
        # resting on the ground: the legs take the weight, the vehicle stays level
        for i in range(12):
            if i != 0 and i != 1 and i != 8:
                ps[i] = 0.0
        ps[S_T] += dt
        return
    rk4(ps[S_X:S_X + 12], ps[S_U:S_U + 5], dt, d, P, xo)
    ps[S_T] += dt
    s = 0.0
    for i in range(12):
        s += xo[i]
    if not math.isfinite(s):  # NaN and inf both propagate through the sum
        ps[S_CRASH] = CRASH_NONFINITE
        ps[S_CRASH_T] = ps[S_T]
        return
    if xo[2] <= 0.0:
        tilt = tilt_rad(xo[6], xo[7])
        if ps[S_LANDED] == 0.0:
            if -xo[5] > P[V_CRASH_SPEED]:
                ps[S_CRASH], ps[S_CRASH_V] = CRASH_SPEED, -xo[5]
            elif tilt > P[V_CRASH_TILT]:
                ps[S_CRASH], ps[S_CRASH_V] = CRASH_TILT, tilt
        ps[S_LANDED] = 1.0
        xo[2] = 0.0
        xo[5] = max(xo[5], 0.0)
        if ps[S_CRASH] != 0.0:
            ps[S_CRASH_T] = ps[S_T]
            for i in range(3):
                xo[3 + i] = 0.0
                xo[9 + i] = 0.0
    else:
        ps[S_LANDED] = 0.0
        # cos a cos b >= 1 - (a^2 + b^2) / 2 for every a, b (cos x >= 1 - x^2 / 2, and a
        # negative factor times one <= 1 is no smaller): while that bound, less 1e-9 for
        # rounding, clears the flip's cosine no flip is possible and the cosines are not taken
        s2 = xo[6] * xo[6] + xo[7] * xo[7]
        if 1.0 - 0.5 * s2 < P[V_COS_FLIP] + 1e-9 and cos(xo[6]) * cos(xo[7]) < P[V_COS_FLIP]:
            ps[S_CRASH], ps[S_CRASH_V], ps[S_CRASH_T] = CRASH_FLIP, tilt_rad(xo[6], xo[7]), ps[S_T]
    for i in range(12):
        ps[i] = xo[i]


_warm = False


def warm() -> None:
    """Load (or compile) what Physics calls, now rather than mid-flight: the first compiled
    call of a process costs about a second (numba's start-up), later ones microseconds."""
    global _warm
    if _warm:
        return
    import sys
    import time
    t0 = time.perf_counter()
    ps = np.zeros(N_STATE)
    P = vehicle_block(VehicleParams())
    d = np.zeros(N_D)
    set_command(ps, P, 0.0, 0.0, 0.0, 0.0)
    disturbance3(0.0, 1e-3, 0.0, np.zeros((0, 9)), np.zeros(1, dtype=np.int64), np.zeros((0, 3)), d)
    wind3(0.0, 1e-3, 0.0, np.zeros((0, 9)), np.zeros(1, dtype=np.int64), np.zeros((0, 3)), d)
    physics_step(ps, P, d, 1e-3, np.zeros(N_WORK))
    _warm = True
    if physics_step.stats.cache_misses and time.perf_counter() - t0 > 0.5:
        print(f"sim_bridge: compiled the physics in {time.perf_counter() - t0:.1f} s (first run only, "
              f"cached for the next runs)", file=sys.stderr, flush=True)


def crash_reason(code: int, value: float, p: VehicleParams) -> str:
    """The words Physics has always used for a crash."""
    if code == CRASH_NONFINITE:
        return "state became non-finite"
    if code == CRASH_SPEED:
        return f"touchdown at {value:.2f} m/s (limit {p.crash_speed_m_s:.2f} m/s)"
    if code == CRASH_TILT:
        return (f"touchdown tilted {math.degrees(value):.0f} deg "
                f"(limit {math.degrees(p.crash_tilt_rad):.0f} deg)")
    return f"flipped: tilt {math.degrees(value):.0f} deg in flight"
