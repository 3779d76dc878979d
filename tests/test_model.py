"""The paper's model, the mixer, the integrator and ground contact."""
import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.integrate import solve_ivp

from sim_bridge import disturbances
from sim_bridge.dynamics import derivative, make_rk4, rk4_step
from sim_bridge.mixer import mix
from sim_bridge.params import VehicleParams
from sim_bridge.physics import Physics

from law_oracles import forces_from_speeds_sq, rotor_speeds_sq

P = VehicleParams()
W = P.mass_kg * P.g_m_s2
HOVER = (W, 0.0, 0.0, 0.0, 0.0)


def test_hover_equilibrium_has_zero_derivative():
    x = (1.0, -2.0, 3.0) + (0.0,) * 9
    assert max(abs(v) for v in derivative(0.0, x, HOVER, P)) < 1e-12


def test_free_fall_matches_closed_form_with_linear_drag():
    # z_ddot = -g - (kfz/m) vz: vz(t) = -(g m/kfz) (1 - exp(-kfz t / m))
    x0 = (0.0, 0.0, 100.0) + (0.0,) * 9
    x = x0
    step = make_rk4(P)
    for _ in range(2000):
        x = step(0.0, x, (0.0,) * 5, 1e-3)
    k = P.kfz_n_s_m / P.mass_kg
    vz = -(P.g_m_s2 / k) * (1.0 - math.exp(-k * 2.0))
    assert x[5] == pytest.approx(vz, rel=1e-9)


def test_angular_drag_opposes_motion_in_both_directions():
    strong = dataclasses.replace(P, kax_nm_s2=1e-3)
    for rate in (5.0, -5.0):
        x = (0.0,) * 9 + (rate, 0.0, 0.0)
        acc = derivative(0.0, x, HOVER, strong)[9]
        assert acc * rate < 0.0


def test_print_drag_form_speeds_up_a_negative_rate():
    printed = dataclasses.replace(P, kax_nm_s2=1e-3, angular_drag="print")
    x = (0.0,) * 9 + (-5.0, 0.0, 0.0)
    assert derivative(0.0, x, HOVER, printed)[9] < 0.0


def test_linear_drag_decays_velocity_exponentially():
    strong = dataclasses.replace(P, kfx_n_s_m=0.25)
    step = make_rk4(strong)
    x = (0.0, 0.0, 10.0, 2.0) + (0.0,) * 8
    for _ in range(1000):
        x = step(0.0, x, HOVER, 1e-3)
    assert x[3] == pytest.approx(2.0 * math.exp(-0.25 / P.mass_kg * 1.0), rel=1e-8)


def test_yaw_is_driven_by_u4_and_pitch_gyro_sign():
    x = (0.0,) * 12
    d = derivative(0.0, x, (W, 0.0, 0.0, 1e-3, 0.0), P)
    assert d[11] == pytest.approx(1e-3 / P.izz_kg_m2)
    assert d[10] == 0.0 and d[9] == 0.0
    # theta_ddot gets +Jr phi_dot omega_r / Iy (SPEC departure 3)
    x = (0.0,) * 9 + (1.0, 0.0, 0.0)
    d = derivative(0.0, x, (W, 0.0, 0.0, 0.0, 100.0), P)
    assert d[10] == pytest.approx(P.jr_kg_m2 * 100.0 / P.iyy_kg_m2)


@settings(max_examples=200, deadline=None)
@given(st.tuples(*[st.floats(-3, 3)] * 12), st.floats(0, 15), st.floats(-0.2, 0.2),
       st.floats(-0.2, 0.2), st.floats(-0.02, 0.02), st.floats(0, 1000))
def test_fast_rk4_equals_reference_rk4(x, u1, u2, u3, u4, wr):
    u = (u1, u2, u3, u4, wr)
    dist = disturbances.from_config({"kind": "sines", "offset": {"x": 0.5}, "terms": {"phi": [[0.5, 1.3]]}})
    a = rk4_step(0.3, x, u, P, 1e-3, dist)
    b = make_rk4(P)(0.3, x, u, 1e-3, dist)
    assert max(abs(i - j) for i, j in zip(a, b)) <= 1e-12 * (1 + max(abs(v) for v in a))


@settings(max_examples=300, deadline=None)
@given(st.tuples(*[st.floats(-3, 3)] * 12), st.floats(0, 15), st.floats(-0.2, 0.2),
       st.floats(-0.2, 0.2), st.floats(-0.02, 0.02), st.floats(0, 1000),
       st.sampled_from(["abs", "print"]), st.sampled_from([1e-3, 2.5e-4, 0.02]))
def test_unrolled_rk4_without_disturbance_equals_reference_rk4(x, u1, u2, u3, u4, wr, drag, h):
    # make_rk4 writes the stages out when there is no disturbance: same model, same result
    p = dataclasses.replace(P, angular_drag=drag)
    u = (u1, u2, u3, u4, wr)
    a = rk4_step(0.3, x, u, p, h)
    step = make_rk4(p)
    b = step(0.3, x, u, h)
    assert max(abs(i - j) for i, j in zip(a, b)) <= 1e-12 * (1 + max(abs(v) for v in a))
    # bit for bit the general path with a zero disturbance (same order of operations)
    assert b == step(0.3, x, u, h, disturbances.NoDisturbance())


@pytest.mark.parametrize("disturbed", [False, True])
def test_fast_rk4_flies_like_the_reference_rk4_in_closed_loop(disturbed):
    """The compiled physics rearranges the model (1/m multiplied, gyroscopic terms factored,
    ...), so its last bits differ from rk4_step's; in a closed loop (absmc-ext, 1 kHz, from a displaced,
    tilted, moving start to hover) the two flights stay at rounding level."""
    from controllers import ModelParams, make_controller
    from controllers.types import Reference, State
    dist = disturbances.from_config({"kind": "sines", "offset": {"x": 0.5},
                                     "terms": {"phi": [[0.5, 1.3]]}}) if disturbed else None
    x0 = (0.3, -0.2, 1.2, 0.4, -0.3, 0.1, 0.1, -0.05, 0.3, 0.5, -0.4, 0.2)
    ref = Reference((0.0, 0.0, 1.0))
    top = P.rotor_speed_max_rad_s ** 2
    flights = []
    for fast in (True, False):
        ph = Physics(P, dist, 1e-3, x0=x0)
        ctrl = make_controller("absmc-ext", ModelParams())
        x, t, xs = x0, 0.0, []
        for _ in range(2000):
            if fast:
                x = ph.x
            cmd = ctrl.update(State(x[0:3], x[3:6], x[6:9], x[9:12]), ref, 1e-3)
            if fast:
                ph.set_command(cmd.thrust_n, *cmd.moment_b_nm)
                ph.step()
                x = ph.x
            else:  # the plain model: reference mixer, rk4_step (the flight stays airborne)
                w = [min(max(v, 0.0), top) for v in rotor_speeds_sq(cmd.thrust_n, *cmd.moment_b_nm, P)]
                x = rk4_step(t, x, forces_from_speeds_sq(w, P), P, 1e-3, dist)
                t += 1e-3
            xs.append(x)
        flights.append(np.array(xs))
    a, b = flights
    scale = np.maximum(np.max(np.abs(b), axis=0), 1e-3)
    assert np.max(np.abs(a - b) / scale) < 1e-11
    assert not np.array_equal(a, b)  # (they do differ: this is not the same arithmetic)


def test_physics_treats_no_disturbance_like_none():
    a, b = Physics(P), Physics(P, disturbances.NoDisturbance())
    for ph in (a, b):
        ph.set_command(1.2 * W, 1e-3, -1e-3, 1e-4)
        ph.run(0.5)
    assert a.x == b.x


def test_rk4_agrees_with_solve_ivp_at_tight_tolerance():
    dist = disturbances.from_config({"kind": "sines", "offset": {"x": 0.5, "y": -0.4},
                                     "terms": {"z": [[0.3, 0.9]], "phi": [[0.5, 1.3]],
                                               "theta": [[0.5, 1.1, 1.57]]}})
    u = (W * 1.05, 2e-3, -1e-3, 1e-4, 820.0)
    x0 = (0.0, 0.0, 1.0, 0.2, -0.1, 0.0, 0.05, -0.03, 0.1, 0.1, 0.2, -0.1)
    step = make_rk4(P)
    x = x0
    for k in range(2000):
        x = step(k * 1e-3, x, u, 1e-3, dist)
    sol = solve_ivp(lambda t, y: derivative(t, y, u, P, dist(t)), (0.0, 2.0), x0,
                    method="DOP853", rtol=1e-11, atol=1e-12)
    assert np.max(np.abs(np.array(x) - sol.y[:, -1])) < 1e-8


@settings(max_examples=300, deadline=None)
@given(st.floats(0.5, 15.0), st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-0.01, 0.01))
def test_mixer_round_trip_inside_limits(u1, u2, u3, u4):
    w = rotor_speeds_sq(u1, u2, u3, u4, P)
    top = P.rotor_speed_max_rad_s ** 2
    applied, saturated = mix(u1, u2, u3, u4, P)
    if all(0.0 <= v <= top for v in w):
        assert not saturated
        assert applied[:4] == pytest.approx((u1, u2, u3, u4), abs=1e-9)
    else:
        assert saturated
        # what is applied is what the clipped rotors really give
        clipped = [min(max(v, 0.0), top) for v in w]
        assert applied == pytest.approx(forces_from_speeds_sq(clipped, P))


def test_mixer_saturates_each_rotor():
    applied, saturated = mix(100.0, 0.0, 0.0, 0.0, P)
    assert saturated and applied[0] == pytest.approx(P.thrust_max_n)
    applied, saturated = mix(-5.0, 0.0, 0.0, 0.0, P)
    assert saturated and applied[0] == 0.0


def test_hover_rotor_speed_is_about_200_rad_s():
    assert 190 < P.hover_rotor_speed_rad_s < 210
    assert 3.5 < P.thrust_max_n / W < 4.5


def test_rests_on_ground_below_weight_and_lifts_off_above():
    ph = Physics(P)
    ph.set_command(0.9 * W, 0.0, 0.0, 0.0)
    ph.run(1.0)
    assert ph.x[2] == 0.0 and ph.landed and ph.crash is None
    ph.set_command(1.2 * W, 0.0, 0.0, 0.0)
    ph.run(0.5)
    assert ph.x[2] > 0.1 and not ph.landed


def test_soft_touchdown_lands_and_hard_touchdown_crashes():
    ph = Physics(P, x0=(0.0, 0.0, 0.05, 0.0, 0.0, -0.5) + (0.0,) * 6)
    ph.set_command(0.95 * W, 0.0, 0.0, 0.0)
    ph.run(0.5)
    assert ph.landed and ph.crash is None
    ph = Physics(P, x0=(0.0, 0.0, 0.05, 0.0, 0.0, -4.0) + (0.0,) * 6)
    ph.set_command(0.0, 0.0, 0.0, 0.0)
    ph.run(0.5)
    assert ph.crash is not None and "touchdown" in ph.crash.reason


def test_tilted_touchdown_is_a_crash():
    ph = Physics(P, x0=(0.0, 0.0, 0.02, 0.0, 0.0, -0.3, 0.9, 0.0, 0.0, 0.0, 0.0, 0.0))
    ph.set_command(0.5 * W, 0.0, 0.0, 0.0)
    ph.run(0.5)
    assert ph.crash is not None and "tilted" in ph.crash.reason


@pytest.mark.parametrize("flip_tilt", [1.4, 0.3, 2.5])
def test_a_flip_is_caught_whatever_the_angles(flip_tilt):
    # physics_step skips the flip's cosines below a bound: its verdict must be the plain test's
    from sim_bridge import kernel as SK
    p = dataclasses.replace(P, flip_tilt_rad=flip_tilt)
    blk = SK.vehicle_block(p)
    rng = np.random.default_rng(7)
    edge = np.stack([flip_tilt + rng.uniform(-1e-3, 1e-3, 500), np.zeros(500)], axis=1)
    angles = np.concatenate([rng.uniform(-4.0, 4.0, (1500, 2)), edge, edge[:, ::-1]])
    flips = 0
    for a, b in angles:
        ps = np.zeros(SK.N_STATE)
        ps[2], ps[6], ps[7] = 5.0, a, b
        SK.set_command(ps, blk, W, 0.0, 0.0, 0.0)
        SK.physics_step(ps, blk, np.zeros(SK.N_D), 1e-9, np.zeros(SK.N_WORK))
        want = math.cos(ps[6]) * math.cos(ps[7]) < math.cos(flip_tilt)
        assert (ps[SK.S_CRASH] == SK.CRASH_FLIP) == want, (a, b)
        flips += want
    assert 100 < flips < len(angles) - 100


def test_non_finite_command_is_refused_and_previous_kept():
    ph = Physics(P)
    ph.set_command(W, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="non-finite"):
        ph.set_command(float("nan"), 0.0, 0.0, 0.0)
    assert ph.applied[0] == pytest.approx(W)


def test_invalid_vehicle_parameters_are_rejected():
    with pytest.raises(ValueError, match="mass_kg"):
        VehicleParams(mass_kg=-1.0)
    with pytest.raises(ValueError, match="angular_drag"):
        VehicleParams(angular_drag="quadratic")


def test_disturbance_models():
    c = disturbances.from_config({"kind": "constant", "value": {"x": 1.0, "psi": 2.0}})
    assert c(3.0) == (1.0, 0.0, 0.0, 0.0, 0.0, 2.0)
    g = disturbances.from_config({"kind": "step_gust", "value": [1, 0, 0, 0, 0, 0], "t_start_s": 1.0, "t_end_s": 2.0})
    assert g(0.5)[0] == 0.0 and g(1.5)[0] == 1.0 and g(2.5)[0] == 0.0
    r1 = disturbances.from_config({"kind": "random", "rms": {"x": 0.5}, "bandwidth_hz": 2.0, "seed": 7})
    r2 = disturbances.from_config({"kind": "random", "rms": {"x": 0.5}, "bandwidth_hz": 2.0, "seed": 7})
    ts = np.linspace(0, 200, 20001)
    xs = np.array([r1(t)[0] for t in ts])
    assert all(r1(t) == r2(t) for t in ts[:50])
    assert np.sqrt(np.mean(xs ** 2)) == pytest.approx(0.5, rel=0.2)
    s = disturbances.from_config([{"kind": "constant", "value": {"z": 1.0}},
                                  {"kind": "constant", "value": {"z": 0.5}}])
    assert s(0.0)[2] == 1.5


@pytest.mark.parametrize("table,match", [
    ({"kind": "gale"}, "unknown disturbance kind 'gale'"),
    ({"kind": "constant", "valu": {}}, "unknown key"),
    ({"kind": "constant", "value": {"w": 1.0}}, "unknown axis"),
    ({"kind": "sines", "terms": {"x": [[1.0]]}}, "amp, omega"),
])
def test_bad_disturbance_config_names_the_problem(table, match):
    with pytest.raises(ValueError, match=match):
        disturbances.from_config(table)
