"""The paper's quadrotor model (eqs. 3-8, with docs/paper.md's departures 1-4) as pure functions.

State x (12, NWU world, ZYX Euler):
    (x, y, z, vx, vy, vz, phi, theta, psi, phi_dot, theta_dot, psi_dot)
Applied input u: (u1 thrust [N], u2, u3, u4 moments [N m], omega_r [rad/s]) as the rotors
really give them (see mixer.py). Disturbance d: (dx, dy, dz [m/s^2], dphi, dtheta, dpsi
[rad/s^2]). Wind w (wx, wy, wz [m/s], world NWU): the drag acts on the airspeed,
-kf (v - w) / m (docs/paper.md, the wind departure); the angular drag is unchanged (wind does
not turn the body: it acts on the velocity relative to the air, not on body rates). With
w = 0 this is the paper's model bit for bit.

`derivative` and `rk4_step` are the plain reference; `make_rk4` steps with the compiled
kernel (sim_bridge.kernel), which the tests pin to them.
"""
from __future__ import annotations

from math import cos, sin

from .params import VehicleParams

ZERO6 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
ZERO3 = (0.0, 0.0, 0.0)
STATE_FIELDS = ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi",
                "phi_dot", "theta_dot", "psi_dot")


def derivative(t: float, x, u, p: VehicleParams, d=ZERO6, w=ZERO3) -> tuple:
    """x_dot = f(t, x, u, p, d, w); t is unused (time-varying inputs come in through u, d
    and w)."""
    _, _, _, vx, vy, vz, phi, th, psi, dphi, dth, dpsi = x
    u1, u2, u3, u4, wr = u
    m = p.mass_kg
    cf, sf = cos(phi), sin(phi)
    ct, st = cos(th), sin(th)
    cp, sp = cos(psi), sin(psi)
    a = u1 / m
    ax = a * (cp * st * cf + sp * sf) - p.kfx_n_s_m / m * (vx - w[0]) + d[0]
    ay = a * (sp * st * cf - cp * sf) - p.kfy_n_s_m / m * (vy - w[1]) + d[1]
    az = a * (ct * cf) - p.g_m_s2 - p.kfz_n_s_m / m * (vz - w[2]) + d[2]
    ix, iy, iz, jr = p.ixx_kg_m2, p.iyy_kg_m2, p.izz_kg_m2, p.jr_kg_m2
    if p.angular_drag == "abs":
        wf, wt, wp = dphi * abs(dphi), dth * abs(dth), dpsi * abs(dpsi)
    else:  # the print's k q_dot^2, kept for reproduction
        wf, wt, wp = dphi * dphi, dth * dth, dpsi * dpsi
    aphi = ((iy - iz) * dth * dpsi - jr * dth * wr - p.kax_nm_s2 * wf + u2) / ix + d[3]
    ath = ((iz - ix) * dphi * dpsi + jr * dphi * wr - p.kay_nm_s2 * wt + u3) / iy + d[4]
    apsi = ((ix - iy) * dphi * dth - p.kaz_nm_s2 * wp + u4) / iz + d[5]
    return (vx, vy, vz, ax, ay, az, dphi, dth, dpsi, aphi, ath, apsi)


def rk4_step(t: float, x, u, p: VehicleParams, h: float, disturbance=None, wind=None) -> tuple:
    """One classical RK4 step with u held over the step; disturbance(t) -> d or None,
    wind(t) -> w (its first three entries, m/s) or None. Reference implementation; `make_rk4`
    gives the same result about 3x faster."""
    f = derivative
    if disturbance is None:
        d0 = d1 = d2 = ZERO6
    else:
        d0, d1, d2 = disturbance(t), disturbance(t + 0.5 * h), disturbance(t + h)
    if wind is None:
        w0 = w1 = w2 = ZERO3
    else:
        w0, w1, w2 = wind(t)[:3], wind(t + 0.5 * h)[:3], wind(t + h)[:3]
    k1 = f(t, x, u, p, d0, w0)
    hh = 0.5 * h
    x2 = tuple(xi + hh * ki for xi, ki in zip(x, k1))
    k2 = f(t + hh, x2, u, p, d1, w1)
    x3 = tuple(xi + hh * ki for xi, ki in zip(x, k2))
    k3 = f(t + hh, x3, u, p, d1, w1)
    x4 = tuple(xi + h * ki for xi, ki in zip(x, k3))
    k4 = f(t + h, x4, u, p, d2, w2)
    h6 = h / 6.0
    return tuple(xi + h6 * (a + 2.0 * b + 2.0 * c + e)
                 for xi, a, b, c, e in zip(x, k1, k2, k3, k4))


def make_rk4(p: VehicleParams):
    """A fast RK4 stepper for fixed parameters: step(t, x, u, h, disturbance, wind) -> x_next.

    The compiled `kernel.rk4` (what Physics and the offline engine step with): the same scheme
    as `rk4_step`, with the parameters folded into constants and the model rearranged to save
    operations (1/m and 1/I multiplied, gyroscopic terms factored, positions and angles as
    x0 + h v0 + h^2/6 (a1 + a2 + a3)). That changes last bits only (tests/test_model.py: one
    step within 1e-12 of `rk4_step`, a closed-loop flight at rounding level too)."""
    import numpy as np

    from . import kernel as K
    from .disturbances import compile_disturbance
    P = K.vehicle_block(p)
    d = np.zeros(K.N_D)
    xo = np.zeros(K.N_WORK)

    def step(t, x, u, h, disturbance=None, wind=None):
        d[:] = 0.0
        if disturbance is not None:
            c = compile_disturbance(disturbance)
            if c is None:
                d[:18] = (*disturbance(t), *disturbance(t + 0.5 * h), *disturbance(t + h))
            else:
                K.disturbance3(float(t), float(h), 0.0, *c, d)
        if wind is not None:
            c = compile_disturbance(wind)
            if c is None:
                from .physics import wind_samples
                d[K.D_WIND:] = wind_samples(wind, t, h)
            else:
                K.wind3(float(t), float(h), 0.0, *c, d)
        K.rk4(np.asarray(x, dtype=np.float64), np.asarray(u, dtype=np.float64), float(h), d, P, xo)
        return tuple(xo[:12].tolist())

    return step
