"""The paper's quadrotor model (eqs. 3-8, with SPEC.md's departures 1-4) as pure functions.

State x (12, NWU world, ZYX Euler):
    (x, y, z, vx, vy, vz, phi, theta, psi, phi_dot, theta_dot, psi_dot)
Applied input u: (u1 thrust [N], u2, u3, u4 moments [N m], omega_r [rad/s]) as the rotors
really give them (see mixer.py). Disturbance d: (dx, dy, dz [m/s^2], dphi, dtheta, dpsi
[rad/s^2]).

Plain floats and math: a 12-state step in numpy is ~20x slower (PERF_NOTES.md).
"""
from __future__ import annotations

from math import cos, sin

from .params import VehicleParams

ZERO6 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
STATE_FIELDS = ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi",
                "phi_dot", "theta_dot", "psi_dot")


def derivative(t: float, x, u, p: VehicleParams, d=ZERO6) -> tuple:
    """x_dot = f(t, x, u, p, d); t is unused (time-varying inputs come in through u and d)."""
    _, _, _, vx, vy, vz, phi, th, psi, dphi, dth, dpsi = x
    u1, u2, u3, u4, wr = u
    m = p.mass_kg
    cf, sf = cos(phi), sin(phi)
    ct, st = cos(th), sin(th)
    cp, sp = cos(psi), sin(psi)
    a = u1 / m
    ax = a * (cp * st * cf + sp * sf) - p.kfx_n_s_m / m * vx + d[0]
    ay = a * (sp * st * cf - cp * sf) - p.kfy_n_s_m / m * vy + d[1]
    az = a * (ct * cf) - p.g_m_s2 - p.kfz_n_s_m / m * vz + d[2]
    ix, iy, iz, jr = p.ixx_kg_m2, p.iyy_kg_m2, p.izz_kg_m2, p.jr_kg_m2
    if p.angular_drag == "abs":
        wf, wt, wp = dphi * abs(dphi), dth * abs(dth), dpsi * abs(dpsi)
    else:  # the print's k q_dot^2, kept for reproduction
        wf, wt, wp = dphi * dphi, dth * dth, dpsi * dpsi
    aphi = ((iy - iz) * dth * dpsi - jr * dth * wr - p.kax_nm_s2 * wf + u2) / ix + d[3]
    ath = ((iz - ix) * dphi * dpsi + jr * dphi * wr - p.kay_nm_s2 * wt + u3) / iy + d[4]
    apsi = ((ix - iy) * dphi * dth - p.kaz_nm_s2 * wp + u4) / iz + d[5]
    return (vx, vy, vz, ax, ay, az, dphi, dth, dpsi, aphi, ath, apsi)


def rk4_step(t: float, x, u, p: VehicleParams, h: float, disturbance=None) -> tuple:
    """One classical RK4 step with u held over the step; disturbance(t) -> d or None.
    Reference implementation; `make_rk4` gives the same result about 3x faster."""
    f = derivative
    if disturbance is None:
        d0 = d1 = d2 = ZERO6
    else:
        d0, d1, d2 = disturbance(t), disturbance(t + 0.5 * h), disturbance(t + h)
    k1 = f(t, x, u, p, d0)
    hh = 0.5 * h
    x2 = tuple(xi + hh * ki for xi, ki in zip(x, k1))
    k2 = f(t + hh, x2, u, p, d1)
    x3 = tuple(xi + hh * ki for xi, ki in zip(x, k2))
    k3 = f(t + hh, x3, u, p, d1)
    x4 = tuple(xi + h * ki for xi, ki in zip(x, k3))
    k4 = f(t + h, x4, u, p, d2)
    h6 = h / 6.0
    return tuple(xi + h6 * (a + 2.0 * b + 2.0 * c + e)
                 for xi, a, b, c, e in zip(x, k1, k2, k3, k4))


def make_rk4(p: VehicleParams):
    """A fast RK4 stepper for fixed parameters: step(t, x, u, h, disturbance) -> x_next.

    The same scheme as `rk4_step`, with the parameters folded into constants and the model
    rearranged to save float operations (each costs ~25 ns here): 1/m and 1/I are
    multiplied, not divided by; the gyroscopic terms are factored, th' (c1 psi' - j1 wr)
    instead of c1 th' psi' - j1 th' wr; sin(th) cos(phi) is shared by the x and y rows; the
    stages are summed as k1 + 2 (k2 + k3) + k4, and positions and angles, whose derivatives
    are state, as x0 + h v0 + h^2/6 (a1 + a2 + a3). That changes last bits only (tests: one
    step within 1e-12 of `rk4_step`, a closed-loop flight at rounding level too;
    docs/performance.md: every controller on every scenario).
    Without a disturbance the four stages are written out in full (calls, tuple building and
    indexing were a third of the step, 11.7 -> 8.1 us), the drag -ka q|q| is +k q^2 with k =
    -ka or +ka by the sign of q (no abs() call, no negated float), and the constants are
    default arguments, so fast locals rather than closure cells. That path equals (==) the
    one through `acc` with a zero disturbance (tested); with a disturbance, `acc` keeps one
    copy of the model.
    """
    m = p.mass_kg
    g = p.g_m_s2
    kfx, kfy, kfz = p.kfx_n_s_m / m, p.kfy_n_s_m / m, p.kfz_n_s_m / m
    ix, iy, iz, jr = p.ixx_kg_m2, p.iyy_kg_m2, p.izz_kg_m2, p.jr_kg_m2
    im, iix, iiy, iiz = 1.0 / m, 1.0 / ix, 1.0 / iy, 1.0 / iz
    c1, c2, c3 = (iy - iz) / ix, (iz - ix) / iy, (ix - iy) / iz
    j1, j2 = jr / ix, jr / iy
    ka1, ka2, ka3 = p.kax_nm_s2 / ix, p.kay_nm_s2 / iy, p.kaz_nm_s2 / iz
    absdrag = p.angular_drag == "abs"

    def acc(vx, vy, vz, phi, th, psi, dphi, dth, dpsi, a, b2, b3, b4, jw1, jw2, d):
        # a = u1/m, b_j = u_j/I_j, jw_j = Jr wr / I_j (fixed over the step)
        cf, sf = cos(phi), sin(phi)
        ct, st = cos(th), sin(th)
        cp, sp = cos(psi), sin(psi)
        stcf = st * cf
        if absdrag:
            wf, wt, wp = dphi * abs(dphi), dth * abs(dth), dpsi * abs(dpsi)
        else:
            wf, wt, wp = dphi * dphi, dth * dth, dpsi * dpsi
        return (a * (cp * stcf + sp * sf) - kfx * vx + d[0],
                a * (sp * stcf - cp * sf) - kfy * vy + d[1],
                a * (ct * cf) - g - kfz * vz + d[2],
                dth * (c1 * dpsi - jw1) - ka1 * wf + b2 + d[3],
                dphi * (c2 * dpsi + jw2) - ka2 * wt + b3 + d[4],
                c3 * dphi * dth - ka3 * wp + b4 + d[5])

    def step_general(t, x, u, h, disturbance=None):
        x0, y0, z0, vx, vy, vz, f0, t0, s0, df, dt_, ds = x
        u1, u2, u3, u4, wr = u
        a, b2, b3, b4, jw1, jw2 = u1 * im, u2 * iix, u3 * iiy, u4 * iiz, j1 * wr, j2 * wr
        if disturbance is None:
            d0 = d1 = d2 = ZERO6
        else:
            d0, d1, d2 = disturbance(t), disturbance(t + 0.5 * h), disturbance(t + h)
        hh = 0.5 * h
        k1 = acc(vx, vy, vz, f0, t0, s0, df, dt_, ds, a, b2, b3, b4, jw1, jw2, d0)
        vx2, vy2, vz2 = vx + hh * k1[0], vy + hh * k1[1], vz + hh * k1[2]
        df2, dt2, ds2 = df + hh * k1[3], dt_ + hh * k1[4], ds + hh * k1[5]
        f2, t2, s2 = f0 + hh * df, t0 + hh * dt_, s0 + hh * ds
        k2 = acc(vx2, vy2, vz2, f2, t2, s2, df2, dt2, ds2, a, b2, b3, b4, jw1, jw2, d1)
        vx3, vy3, vz3 = vx + hh * k2[0], vy + hh * k2[1], vz + hh * k2[2]
        df3, dt3, ds3 = df + hh * k2[3], dt_ + hh * k2[4], ds + hh * k2[5]
        f3, t3, s3 = f0 + hh * df2, t0 + hh * dt2, s0 + hh * ds2
        k3 = acc(vx3, vy3, vz3, f3, t3, s3, df3, dt3, ds3, a, b2, b3, b4, jw1, jw2, d1)
        vx4, vy4, vz4 = vx + h * k3[0], vy + h * k3[1], vz + h * k3[2]
        df4, dt4, ds4 = df + h * k3[3], dt_ + h * k3[4], ds + h * k3[5]
        f4, t4, s4 = f0 + h * df3, t0 + h * dt3, s0 + h * ds3
        k4 = acc(vx4, vy4, vz4, f4, t4, s4, df4, dt4, ds4, a, b2, b3, b4, jw1, jw2, d2)
        h6 = h / 6.0
        hh6 = h * h6
        # RK4 on x' = v, v' = a (see step): a23 = a2 + a3, a123 = a1 + a2 + a3
        a23 = (k2[0] + k3[0], k2[1] + k3[1], k2[2] + k3[2], k2[3] + k3[3], k2[4] + k3[4], k2[5] + k3[5])
        a123 = (k1[0] + a23[0], k1[1] + a23[1], k1[2] + a23[2], k1[3] + a23[3], k1[4] + a23[4],
                k1[5] + a23[5])
        return (x0 + h * vx + hh6 * a123[0],
                y0 + h * vy + hh6 * a123[1],
                z0 + h * vz + hh6 * a123[2],
                vx + h6 * (a123[0] + a23[0] + k4[0]),
                vy + h6 * (a123[1] + a23[1] + k4[1]),
                vz + h6 * (a123[2] + a23[2] + k4[2]),
                f0 + h * df + hh6 * a123[3],
                t0 + h * dt_ + hh6 * a123[4],
                s0 + h * ds + hh6 * a123[5],
                df + h6 * (a123[3] + a23[3] + k4[3]),
                dt_ + h6 * (a123[4] + a23[4] + k4[4]),
                ds + h6 * (a123[5] + a23[5] + k4[5]))

    if not absdrag:  # the print's k q_dot^2: rare (reproduction only), no unrolled copy
        return step_general

    def step(t, x, u, h, disturbance=None, cos=cos, sin=sin, g=g, kfx=kfx, kfy=kfy, kfz=kfz,
             im=im, iix=iix, iiy=iiy, iiz=iiz, c1=c1, c2=c2, c3=c3, j1=j1, j2=j2, ka1=ka1,
             ka2=ka2, ka3=ka3, nka1=-ka1, nka2=-ka2, nka3=-ka3):
        if disturbance is not None:
            return step_general(t, x, u, h, disturbance)
        # stage k: (ax, ay, az) linear and (af, at, as) angular accelerations at the stage
        # point (v*, f*, t*, s*, df*, dt*, ds*); x1 = x
        x0, y0, z0, vx1, vy1, vz1, f1, t1, s1, df1, dt1, ds1 = x
        u1, u2, u3, u4, wr = u
        a = u1 * im
        b2 = u2 * iix
        b3 = u3 * iiy
        b4 = u4 * iiz
        jw1 = j1 * wr
        jw2 = j2 * wr
        hh = 0.5 * h
        cf = cos(f1)
        sf = sin(f1)
        ct = cos(t1)
        st = sin(t1)
        cp = cos(s1)
        sp = sin(s1)
        stcf = st * cf
        ax1 = a * (cp * stcf + sp * sf) - kfx * vx1
        ay1 = a * (sp * stcf - cp * sf) - kfy * vy1
        az1 = a * (ct * cf) - g - kfz * vz1
        af1 = dt1 * (c1 * ds1 - jw1) + (nka1 if df1 > 0.0 else ka1) * (df1 * df1) + b2
        at1 = df1 * (c2 * ds1 + jw2) + (nka2 if dt1 > 0.0 else ka2) * (dt1 * dt1) + b3
        as1 = c3 * df1 * dt1 + (nka3 if ds1 > 0.0 else ka3) * (ds1 * ds1) + b4
        vx2 = vx1 + hh * ax1
        vy2 = vy1 + hh * ay1
        vz2 = vz1 + hh * az1
        df2 = df1 + hh * af1
        dt2 = dt1 + hh * at1
        ds2 = ds1 + hh * as1
        f2 = f1 + hh * df1
        t2 = t1 + hh * dt1
        s2 = s1 + hh * ds1
        cf = cos(f2)
        sf = sin(f2)
        ct = cos(t2)
        st = sin(t2)
        cp = cos(s2)
        sp = sin(s2)
        stcf = st * cf
        ax2 = a * (cp * stcf + sp * sf) - kfx * vx2
        ay2 = a * (sp * stcf - cp * sf) - kfy * vy2
        az2 = a * (ct * cf) - g - kfz * vz2
        af2 = dt2 * (c1 * ds2 - jw1) + (nka1 if df2 > 0.0 else ka1) * (df2 * df2) + b2
        at2 = df2 * (c2 * ds2 + jw2) + (nka2 if dt2 > 0.0 else ka2) * (dt2 * dt2) + b3
        as2 = c3 * df2 * dt2 + (nka3 if ds2 > 0.0 else ka3) * (ds2 * ds2) + b4
        vx3 = vx1 + hh * ax2
        vy3 = vy1 + hh * ay2
        vz3 = vz1 + hh * az2
        df3 = df1 + hh * af2
        dt3 = dt1 + hh * at2
        ds3 = ds1 + hh * as2
        f3 = f1 + hh * df2
        t3 = t1 + hh * dt2
        s3 = s1 + hh * ds2
        cf = cos(f3)
        sf = sin(f3)
        ct = cos(t3)
        st = sin(t3)
        cp = cos(s3)
        sp = sin(s3)
        stcf = st * cf
        ax3 = a * (cp * stcf + sp * sf) - kfx * vx3
        ay3 = a * (sp * stcf - cp * sf) - kfy * vy3
        az3 = a * (ct * cf) - g - kfz * vz3
        af3 = dt3 * (c1 * ds3 - jw1) + (nka1 if df3 > 0.0 else ka1) * (df3 * df3) + b2
        at3 = df3 * (c2 * ds3 + jw2) + (nka2 if dt3 > 0.0 else ka2) * (dt3 * dt3) + b3
        as3 = c3 * df3 * dt3 + (nka3 if ds3 > 0.0 else ka3) * (ds3 * ds3) + b4
        vx4 = vx1 + h * ax3
        vy4 = vy1 + h * ay3
        vz4 = vz1 + h * az3
        df4 = df1 + h * af3
        dt4 = dt1 + h * at3
        ds4 = ds1 + h * as3
        f4 = f1 + h * df3
        t4 = t1 + h * dt3
        s4 = s1 + h * ds3
        cf = cos(f4)
        sf = sin(f4)
        ct = cos(t4)
        st = sin(t4)
        cp = cos(s4)
        sp = sin(s4)
        stcf = st * cf
        ax4 = a * (cp * stcf + sp * sf) - kfx * vx4
        ay4 = a * (sp * stcf - cp * sf) - kfy * vy4
        az4 = a * (ct * cf) - g - kfz * vz4
        af4 = dt4 * (c1 * ds4 - jw1) + (nka1 if df4 > 0.0 else ka1) * (df4 * df4) + b2
        at4 = df4 * (c2 * ds4 + jw2) + (nka2 if dt4 > 0.0 else ka2) * (dt4 * dt4) + b3
        as4 = c3 * df4 * dt4 + (nka3 if ds4 > 0.0 else ka3) * (ds4 * ds4) + b4
        # RK4 on x' = v, v' = a: v1 = v0 + h/6 (a1 + 2 (a2 + a3) + a4), and
        # x1 = x0 + h/6 (v1 + 2 (v2 + v3) + v4) = x0 + h v0 + h^2/6 (a1 + a2 + a3)
        h6 = h / 6.0
        hh6 = h * h6
        ax23 = ax2 + ax3
        ay23 = ay2 + ay3
        az23 = az2 + az3
        af23 = af2 + af3
        at23 = at2 + at3
        as23 = as2 + as3
        ax123 = ax1 + ax23
        ay123 = ay1 + ay23
        az123 = az1 + az23
        af123 = af1 + af23
        at123 = at1 + at23
        as123 = as1 + as23
        return (x0 + h * vx1 + hh6 * ax123,
                y0 + h * vy1 + hh6 * ay123,
                z0 + h * vz1 + hh6 * az123,
                vx1 + h6 * (ax123 + ax23 + ax4),
                vy1 + h6 * (ay123 + ay23 + ay4),
                vz1 + h6 * (az123 + az23 + az4),
                f1 + h * df1 + hh6 * af123,
                t1 + h * dt1 + hh6 * at123,
                s1 + h * ds1 + hh6 * as123,
                df1 + h6 * (af123 + af23 + af4),
                dt1 + h6 * (at123 + at23 + at4),
                ds1 + h6 * (as123 + as23 + as4))

    return step
