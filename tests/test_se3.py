"""se3 (controllers/se3.py): Lee, Leok and McClamroch's geometric tracking control.

The property the paper proves (its Proposition 1): from any attitude with Psi(R, Rd) < 2 and a
small enough rate error, the attitude errors converge exponentially, Psi(t) <= alpha2
exp(-beta2 t), with alpha2 and beta2 given by the gains and J. The law maps eq. 16 onto the
project's Euler-rate model exactly (module docstring), so on that model the attitude loop is
eq. 16's closed loop and the bound must hold. Plus the pieces the law is built from: the
derivatives of the desired frame, the z-up frame conversion, and a flight of the helix.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import controllers
from controllers.se3 import desired_frame, unit_derivs
from controllers.types import Reference, State
from quadlink.base.frames import rotation_matrix
from sim_bridge.dynamics import rk4_step
from sim_bridge.params import VehicleParams

# the rotor gyroscopic term off on both sides: omega_r is estimated from a mixing that a
# thrust of zero (upside down) cannot realise; the rigid-body part is what eq. 16 is about
MODEL = dataclasses.replace(controllers.ModelParams(), jr_kg_m2=0.0, rotor_limits=False)
VEHICLE = dataclasses.replace(VehicleParams(), jr_kg_m2=0.0)
GAINS = controllers.Se3Gains()


def _rodrigues(axis, angle):
    n = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -n[2], n[1]], [n[2], 0, -n[0]], [-n[1], n[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def _euler(r):
    return (math.atan2(r[2, 1], r[2, 2]), -math.asin(r[2, 0]), math.atan2(r[1, 0], r[0, 0]))


def _attitude_flight(axis, angle, duration_s=2.0, dt=1e-3):
    """Psi(R, Rd) per tick, from rest at attitude rot(axis, angle), the reference following the
    vehicle's own position and velocity (so Rd is level, heading 0). The vehicle is the model
    of eq. 8 integrated by RK4 with the commanded thrust and moments (no mixer: a thrust near
    zero upside down would otherwise cancel the moments)."""
    c = controllers.make_controller("se3", MODEL, GAINS)
    x = (0.0, 0.0, 100.0, 0.0, 0.0, 0.0, *_euler(_rodrigues(axis, angle)), 0.0, 0.0, 0.0)
    psi = []
    for _ in range(round(duration_s / dt)):
        cmd = c.update(State(x[0:3], x[3:6], x[6:9], x[9:12]), Reference(x[0:3], x[3:6]), dt)
        rd = np.array(rotation_matrix(cmd.att_d_euler_rad))
        r = np.array(rotation_matrix(x[6:9]))
        psi.append(0.5 * (3.0 - np.trace(rd.T @ r)))
        m = cmd.moment_b_nm
        x = rk4_step(0.0, x, (cmd.thrust_n, m[0], m[1], m[2], 0.0), VEHICLE, dt)
    return np.array(psi)


def _lee_bound(psi0, psi1):
    """Proposition 1's (alpha2, beta2) for eW(0) = 0: V2 = 1/2 eW.J eW + kR Psi + c2 eR.eW,
    z M21 z <= V2 <= z M22 z, V2_dot <= -z W2 z (z = (|eR|, |eW|)), Psi <= |eR|^2 / (2 - psi1);
    beta2 = lambda_min(W2) / lambda_max(M22), the best over the c2 the paper allows."""
    kr, kw = GAINS.kr_nm_rad, GAINS.kw_nm_s_rad
    lm, lM = min(MODEL.inertia), max(MODEL.inertia)
    c2_max = min(kw, 4 * kw * kr * lm ** 2 / (kw ** 2 * lM + 4 * kr * lm ** 2), math.sqrt(kr * lm))
    best = None
    for c2 in np.linspace(1e-3, 1 - 1e-3, 400) * c2_max:
        m21 = 0.5 * np.array([[kr, -c2], [-c2, lm]])
        m22 = 0.5 * np.array([[2 * kr / (2 - psi1), c2], [c2, lM]])
        w2 = np.array([[c2 * kr / lM, -c2 * kw / (2 * lm)], [-c2 * kw / (2 * lm), kw - c2]])
        lw = np.linalg.eigvalsh(w2)[0]
        if lw <= 0:
            continue
        beta = lw / np.linalg.eigvalsh(m22)[-1]
        alpha = kr * psi0 / ((2 - psi1) * np.linalg.eigvalsh(m21)[0])
        if best is None or beta > best[1]:
            best = (alpha, beta)
    return best


def _decay_rate(psi, dt, lo=1e-11, hi=1e-2):
    """-slope of log Psi's upper envelope (max over the future: the error oscillates) where
    it lies in [lo, hi] (below lo: rounding)."""
    env = np.maximum.accumulate(psi[::-1])[::-1]
    t = np.arange(len(psi)) * dt
    sel = (env > lo) & (env < hi)
    assert sel.sum() > 50
    return -np.polyfit(t[sel], np.log(env[sel]), 1)[0]


# 150 deg about axes near roll (Psi(0) = 1 - cos 150 deg = 1.87 < 2): the ZYX pitch of every
# attitude on the way stays well inside +-90 deg, where the Euler-rate model is regular
AXES = [(1, 0, 0), (1, 0.3, 0), (1, 0, 0.3), (1, -0.3, 0.2), (1, 0.2, -0.3)]


@pytest.mark.parametrize("axis", AXES, ids=lambda a: "axis" + "_".join(map(str, a)))
def test_attitude_converges_exponentially_from_150_degrees(axis):
    """Measured (1 kHz): Psi envelope decays at 15.4-26.8 1/s once below 1e-2 (at 0.4-0.5 s);
    the linearisation's slowest rate for Psi is 2 kW / (2 lambda_max(J)) = 15.0 1/s (yaw's
    underdamped pair), asserted with a 20 % margin. Proposition 1's envelope, far more
    conservative (beta2 ~ 1e-2 1/s), must hold at every tick."""
    dt = 1e-3
    psi = _attitude_flight(axis, math.radians(150.0))
    psi0 = psi[0]
    assert psi0 == pytest.approx(1.0 - math.cos(math.radians(150.0)), rel=1e-9)
    alpha2, beta2 = _lee_bound(psi0, 0.5 * (psi0 + 2.0))
    t = np.arange(len(psi)) * dt
    assert np.all(psi <= np.minimum(2.0, alpha2 * np.exp(-beta2 * t)) + 1e-12)
    rate = _decay_rate(psi, dt)
    lam_max = max(MODEL.inertia)
    assert GAINS.kw_nm_s_rad ** 2 < 4 * lam_max * GAINS.kr_nm_rad  # yaw underdamped: rate kW/J
    linear_rate = GAINS.kw_nm_s_rad / lam_max
    assert rate >= max(beta2, 0.8 * linear_rate), (rate, beta2, linear_rate)
    assert psi[-1] < 1e-9


def test_a_rotation_beyond_the_region_is_not_claimed_but_an_inverted_start_still_recovers():
    """Psi(0) = 2 (upside down) is outside Proposition 1 (eR = 0 there: no torque from the
    error). A start 1 deg short of it recovers (slower: eR = sin 179 deg is tiny)."""
    psi = _attitude_flight((1, 0.1, 0.0), math.radians(179.0), duration_s=3.0)
    assert psi[-1] < 1e-6


def _finite_diff_check(fn, t0=0.3, h=1e-4):
    (a0, a1, a2) = fn(t0 - h), fn(t0), fn(t0 + h)
    return a0, a1, a2, h


def test_the_desired_frame_derivatives_match_finite_differences():
    """Wd and Wd_dot from the desired-attitude construction differentiated, against differences of Rd(t) for a smooth
    b3d(t) and heading psi_d(t)."""
    def x_of(t):
        return (np.array([0.3 * math.sin(2 * t), -0.2 * math.cos(3 * t), 1.0 + 0.1 * t]),
                np.array([0.6 * math.cos(2 * t), 0.6 * math.sin(3 * t), 0.1]),
                np.array([-1.2 * math.sin(2 * t), 1.8 * math.cos(3 * t), 0.0]))

    def frame(t):
        x, xd, xdd = x_of(t)
        psi, dpsi, ddpsi = 0.5 * math.sin(t), 0.5 * math.cos(t), -0.5 * math.sin(t)
        b1, b2, b3, wd, wdd = desired_frame(tuple(x), tuple(xd), tuple(xdd), psi, dpsi, ddpsi)
        return np.column_stack([b1, b2, b3]), np.array(wd), np.array(wdd)

    t0, h = 0.3, 1e-5
    (r_m, w_m, _), (r0, w0, wdd0), (r_p, w_p, _) = frame(t0 - h), frame(t0), frame(t0 + h)
    assert np.allclose(r0.T @ r0, np.eye(3), atol=1e-12) and np.linalg.det(r0) == pytest.approx(1.0)
    omega_hat = r0.T @ (r_p - r_m) / (2 * h)
    w_fd = np.array([omega_hat[2, 1], omega_hat[0, 2], omega_hat[1, 0]])
    assert np.allclose(w0, w_fd, atol=1e-7)
    assert np.allclose(wdd0, (w_p - w_m) / (2 * h), atol=1e-5)
    # b3 is the normalised x, and unit_derivs' derivatives are those of x / |x|
    x, xd, xdd = x_of(t0)
    b, bd, bdd = map(np.array, unit_derivs(tuple(x), tuple(xd), tuple(xdd)))
    unit = lambda t: x_of(t)[0] / np.linalg.norm(x_of(t)[0])  # noqa: E731
    assert np.allclose(bd, (unit(t0 + h) - unit(t0 - h)) / (2 * h), atol=1e-8)
    assert np.allclose(bdd, (unit(t0 + h) - 2 * unit(t0) + unit(t0 - h)) / h ** 2, atol=1e-4)


def test_z_up_frames_thrust_lifts_and_north_error_pitches_forward():
    """The paper's z-down law in NWU/FLU: a vehicle below its reference asks for more than its
    weight; a reference to the north tilts the thrust north (theta_d > 0, R e3 . x > 0) and one
    to the west rolls it west (phi_d < 0); the desired heading is the reference yaw."""
    c = controllers.make_controller("se3", controllers.ModelParams())
    hover = State((0.0, 0.0, 1.0), (0.0,) * 3, (0.0,) * 3, (0.0,) * 3)
    mg = controllers.ModelParams().mass_kg * 9.81
    assert c.update(hover, Reference((0.0, 0.0, 1.5)), 1e-3).thrust_n > mg
    c.reset()
    cmd = c.update(hover, Reference((1.0, 0.0, 1.0)), 1e-3)
    assert cmd.att_d_euler_rad[1] > 0.05 and abs(cmd.att_d_euler_rad[0]) < 1e-12
    c.reset()
    cmd = c.update(hover, Reference((0.0, 1.0, 1.0)), 1e-3)
    assert cmd.att_d_euler_rad[0] < -0.05
    c.reset()
    cmd = c.update(hover, Reference((0.0, 0.0, 1.0), yaw_rad=0.7), 1e-3)
    assert cmd.att_d_euler_rad == pytest.approx((0.0, 0.0, 0.7), abs=1e-12)
    assert cmd.moment_b_nm[2] > 0.0  # turn left (FLU z up) towards +0.7 rad


def test_se3_tracks_the_nominal_helix_like_bsc():
    """C1-like: steady RMS <= 5 mm on nominal (measured 0.55 mm, BSC 0.55: the gains match
    BSC's loops, configs/controllers.toml)."""
    from quadlink.offline.scenarios import load_scenario
    from quadlink.offline.simulate import simulate
    m = simulate("se3", load_scenario("nominal")).metrics
    assert not m["diverged"] and m["steady_rms_error_m"] <= 5e-3


def _oracle(state, ref, model, gains):
    """Lee et al.'s law written out with numpy matrices, for a first update (the filter at rest
    on b3d, so b3d_dot = 0 and Wd comes from the heading's rate alone), no limit acting: A,
    f = A . R e3, Rd by the desired-attitude construction, eR, eW, eq. 16's angular acceleration, and the moments
    that give it on the Euler-rate model (omega_r from a hover's rotors is irrelevant: Jr = 0)."""
    m, g = model.mass_kg, model.g_m_s2
    kf = np.array(model.drag_over_mass())
    x, v = np.array(state.pos_w_m), np.array(state.vel_w_m_s)
    a = (-gains.kx_n_m * (x - ref.pos_w_m) - gains.kv_n_s_m * (v - ref.vel_w_m_s)) / m \
        + np.array(ref.acc_w_m_s2) + kf * v + np.array([0.0, 0.0, g])
    r = np.array(rotation_matrix(state.euler_rad))
    f = m * a @ r[:, 2]

    def rd_of(psi):
        b3 = a / np.linalg.norm(a)
        b2 = np.cross(b3, [math.cos(psi), math.sin(psi), 0.0])
        b2 /= np.linalg.norm(b2)
        return np.column_stack([np.cross(b2, b3), b2, b3])

    h = 1e-5
    rd = rd_of(ref.yaw_rad)
    vee = lambda s: np.array([s[2, 1], s[0, 2], s[1, 0]])  # noqa: E731
    # b3d fixed: Wd = psi' k(psi), Wd_dot = psi'' k(psi) + psi'^2 k'(psi), k = vee(Rd^T dRd/dpsi)
    k = lambda p: vee(rd_of(p).T @ (rd_of(p + h) - rd_of(p - h)) / (2 * h))  # noqa: E731
    p0, dp, ddp = ref.yaw_rad, ref.yaw_rate_rad_s, ref.yaw_acc_rad_s2
    wd = dp * k(p0)
    wdd = ddp * k(p0) + dp * dp * (k(p0 + 1e-4) - k(p0 - 1e-4)) / 2e-4
    er = 0.5 * vee(rd.T @ r - r.T @ rd)
    phi, th, _ = state.euler_rad
    dphi, dth, dpsi = state.euler_rate_rad_s
    wmat = np.array([[1, 0, -math.sin(th)], [0, math.cos(phi), math.sin(phi) * math.cos(th)],
                     [0, -math.sin(phi), math.cos(phi) * math.cos(th)]])
    w = wmat @ np.array(state.euler_rate_rad_s)
    ew = w - r.T @ rd @ wd
    j = np.diag(model.inertia)
    wdot = np.linalg.solve(j, -gains.kr_nm_rad * er - gains.kw_nm_s_rad * ew) \
        - (np.cross(w, r.T @ rd @ wd) - r.T @ rd @ wdd)
    # W(eta)_dot eta_dot by differencing W along the Euler rates
    wm = lambda e: np.array([[1, 0, -math.sin(e[1])], [0, math.cos(e[0]), math.sin(e[0]) * math.cos(e[1])],  # noqa: E731
                             [0, -math.sin(e[0]), math.cos(e[0]) * math.cos(e[1])]])
    eta, deta = np.array(state.euler_rad), np.array(state.euler_rate_rad_s)
    wdot_eta = (wm(eta + h * deta) - wm(eta - h * deta)) / (2 * h) @ deta
    eta_dd = np.linalg.solve(wmat, wdot - wdot_eta)
    ix, iy, iz = model.inertia
    ka = np.array(model.drag_over_inertia())
    drift = np.array([(iy - iz) / ix * dth * dpsi, (iz - ix) / iy * dphi * dpsi,
                      (ix - iy) / iz * dphi * dth]) - ka * deta * np.abs(deta)
    u = j @ (eta_dd - drift)
    rate_sp = r.T @ rd @ wd - gains.kr_nm_rad / gains.kw_nm_s_rad * er
    return f, u, rate_sp


def test_the_compiled_law_is_eq_19_on_the_model():
    """Random states and references near the helix's envelope (errors of centimetres, tilts and
    rates of tenths; the few where a limit acts are skipped): the compiled law's thrust,
    moments and rate setpoint against the numpy oracle above, to 1e-6 relative (the oracle
    differentiates by finite differences)."""
    model = dataclasses.replace(controllers.ModelParams(), jr_kg_m2=0.0, rotor_limits=False)
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(60):
        s = State(tuple(rng.normal(0, 0.05, 3) + (0, 0, 1)), tuple(rng.normal(0, 0.3, 3)),
                  tuple(rng.normal(0, 0.2, 3)), tuple(rng.normal(0, 0.5, 3)))
        ref = Reference(tuple(rng.normal(0, 0.05, 3) + (0, 0, 1)), tuple(rng.normal(0, 0.3, 3)),
                        tuple(rng.normal(0, 0.5, 3)), yaw_rad=float(rng.normal(0, 0.5)),
                        yaw_rate_rad_s=float(rng.normal(0, 0.5)),
                        yaw_acc_rad_s2=float(rng.normal(0, 0.5)))
        c = controllers.make_controller("se3", model, GAINS)
        cmd = c.update(s, ref, 1e-3)
        if cmd.diag.saturated:  # a tilt or thrust limit acted: the oracle has none
            continue
        checked += 1
        f, u, rate = _oracle(s, ref, model, GAINS)
        assert cmd.thrust_n == pytest.approx(f, rel=1e-9)
        assert np.allclose(cmd.moment_b_nm, u, rtol=1e-6, atol=1e-8), (cmd.moment_b_nm, u)
        assert np.allclose(cmd.rate_d_b_rad_s, rate, rtol=1e-6, atol=1e-8)
    assert checked >= 40
