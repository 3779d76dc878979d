"""Property tests of the controllers' building blocks and of every controller's outputs over
many inputs (hypothesis), and the return to hover from drawn start states."""
from __future__ import annotations

import dataclasses
import functools
import math
import os

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from controllers import NAMES, make_controller
from law_oracles import (CommandFilter, RotorModel, body_rates, rotor_speeds_sq, switch,
                         thrust_and_angles, wrap_pi)
from controllers.params import ModelParams
from controllers.types import Reference, State
from quadlink.base.frames import euler_rates_to_body_rates, rotation_matrix
from quadlink.base.trajectories import Hover
from quadlink.offline.engine import fly
from quadlink.offline.scenarios import load_scenario
from sim_bridge.mixer import mix
from sim_bridge.params import VehicleParams

MODEL = ModelParams()
M, G, TMAX, TT = MODEL.mass_kg, MODEL.g_m_s2, MODEL.thrust_max_n, math.tan(MODEL.tilt_max_rad)

finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)
angle = st.floats(min_value=-3.0, max_value=3.0)
small_angle = st.floats(min_value=-0.5, max_value=0.5)


@given(v1=st.floats(-3.0, 3.0), v2=st.floats(-3.0, 3.0), v3=st.floats(-3.0, 3.0), psi=angle)
def test_eq20_angles_and_eq10_thrust_invert_eq9_when_nothing_saturates(v1, v2, v3, psi):
    u1, phi, th, sat = thrust_and_angles(v1, v2, v3, psi, M, G, TMAX, TT)
    assert not sat
    r = rotation_matrix((phi, th, psi))
    a = tuple(u1 / M * r[i][2] for i in range(3))  # eq. 9: (u1/m) R e3 - g e3
    assert math.isclose(a[0], v1, abs_tol=1e-9)
    assert math.isclose(a[1], v2, abs_tol=1e-9)
    assert math.isclose(a[2] - G, v3, abs_tol=1e-9)


@given(v1=finite, v2=finite, v3=finite, psi=angle)
def test_thrust_and_tilt_never_exceed_their_limits(v1, v2, v3, psi):
    u1, phi, th, sat = thrust_and_angles(v1, v2, v3, psi, M, G, TMAX, TT)
    assert 0.0 < u1 <= TMAX * (1 + 1e-12)
    assert math.acos(min(1.0, math.cos(phi) * math.cos(th))) <= MODEL.tilt_max_rad + 1e-9
    assert all(math.isfinite(v) for v in (u1, phi, th))


@given(phi=angle, th=st.floats(-1.5, 1.5), dphi=finite, dth=finite, dpsi=finite)
def test_w_eta_product_agrees_with_quadlink_frames(phi, th, dphi, dth, dpsi):
    a = body_rates(phi, th, dphi, dth, dpsi)
    b = euler_rates_to_body_rates((phi, th, 0.0), (dphi, dth, dpsi))
    for x, y in zip(a, b):
        assert math.isclose(x, y, rel_tol=1e-12, abs_tol=1e-9)


@given(a=st.floats(-1e4, 1e4))
def test_wrap_pi_gives_the_same_angle_in_range(a):
    w = wrap_pi(a)
    assert -math.pi <= w < math.pi
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)


@given(s=finite, eps=st.floats(1e-3, 10.0))
def test_switches_are_odd_and_bounded(s, eps):
    for kind in ("tanh", "sign"):
        v = switch(s, eps, kind)
        assert -1.0 <= v <= 1.0
        assert switch(-s, eps, kind) == -v
    assert switch(s, eps, "sign") in (-1.0, 0.0, 1.0)


# no deadline: the first example loads the vehicle's compiled mixer from numba's cache, which
# took 350 ms on a busy machine (hypothesis's default deadline is 200 ms: a wall-clock flake)
@settings(deadline=None)
@given(u1=st.floats(0.0, TMAX), u2=st.floats(-1.0, 1.0), u3=st.floats(-1.0, 1.0),
       u4=st.floats(-0.5, 0.5))
@example(u1=0.001, u2=0.0, u3=0.000125, u4=2.7689670440256264e-117)  # rotors 1, 3 at exactly 0
def test_yaw_gives_way_first_and_only_as_much_as_needed(u1, u2, u3, u4):
    rm = RotorModel(MODEL)
    v = VehicleParams()
    u4s, wr, sat = rm.shape(u1, u2, u3, u4)
    _, roll_pitch_infeasible = mix(u1, u2, u3, 0.0, v)
    _, any_clip = mix(u1, u2, u3, u4, v)
    if not any_clip:
        # nothing to give up; at the very edge of the window the mixer's float sums and the
        # window's comparisons can disagree by rounding (a rotor at exactly zero speed)
        assert u4s == pytest.approx(u4, rel=1e-12, abs=1e-12)
        assert not sat or abs(u4s - u4) <= 1e-12
    elif not roll_pitch_infeasible:
        assert sat and abs(u4s) < abs(u4) and u4s * u4 >= 0.0
        w2 = rotor_speeds_sq(u1, u2, u3, u4s, v)
        top = v.rotor_speed_max_rad_s ** 2
        assert all(-1e-6 <= w <= top + 1e-6 for w in w2)  # all rotors within range now


@given(r1=small_angle, r2=small_angle, dt=st.floats(1e-4, 0.02), n=st.integers(1, 300))
def test_command_filter_approaches_a_step_without_overshoot(r1, r2, dt, n):
    f = CommandFilter(50.0)
    f.update(0.0, 0.0, dt)
    for _ in range(n):
        x1, v1, a1, x2, v2, a2 = f.update(r1, r2, dt)
        assert min(0.0, r1) - 1e-12 <= x1 <= max(0.0, r1) + 1e-12
        assert min(0.0, r2) - 1e-12 <= x2 <= max(0.0, r2) + 1e-12
        assert all(math.isfinite(v) for v in (v1, a1, v2, a2))


vec_pos = st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-1, 6))
vec_vel = st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-5, 5))
vec_eul = st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-3.1, 3.1))
vec_rate = st.tuples(st.floats(-10, 10), st.floats(-10, 10), st.floats(-10, 10))
states = st.builds(State, vec_pos, vec_vel, vec_eul, vec_rate)
refs = st.builds(Reference, vec_pos, vec_vel, st.tuples(*[st.floats(-3, 3)] * 3),
                 st.tuples(*[st.floats(-3, 3)] * 3), st.floats(-3.1, 3.1), st.floats(-1, 1),
                 st.floats(-1, 1))


@settings(max_examples=60, deadline=None)
@given(seq=st.lists(st.tuples(states, refs, st.floats(1e-4, 0.05)), min_size=1, max_size=20))
def test_every_controller_gives_finite_bounded_commands_and_bounded_estimates(seq):
    for name in NAMES:
        ctrl = make_controller(name, MODEL)
        g = ctrl.gains
        for s, r, dt in seq:
            cmd = ctrl.update(s, r, dt)
            vals = (cmd.thrust_n, *cmd.moment_b_nm, *cmd.att_d_euler_rad, *cmd.rate_d_b_rad_s)
            assert all(math.isfinite(v) for v in vals), (name, cmd)
            assert 0.0 < cmd.thrust_n <= MODEL.thrust_max_n * (1 + 1e-12)
            d = cmd.diag
            if d.c1_hat is not None:
                hi = g.c1_max_pos_m_s2 + g.c1_max_att_rad_s2
                assert all(0.0 <= c <= h for c, h in zip(d.c1_hat, hi))
            if d.rho is not None:
                lo = (g.rho_min_pos_1_s,) * 3 + (g.rho_min_att_1_rad,) * 3
                hi = (g.rho_max_pos_1_s,) * 3 + (g.rho_max_att_1_rad,) * 3
                assert all(a <= x <= b for x, a, b in zip(d.rho, lo, hi))


# ---------------------------------------------------------------------------------------------
# return to hover from drawn start states: displaced, moving, tilted, yawed, rotating

# Examples per run: 100 in CI (derandomized, conftest.py); more on demand, e.g.
#     QUADLINK_HYPOTHESIS_EXAMPLES=2000 HYPOTHESIS_PROFILE=explore python -m pytest -k hover
HOVER_EXAMPLES = int(os.environ.get("QUADLINK_HYPOTHESIS_EXAMPLES", "100"))


@functools.lru_cache(maxsize=1)
def _hover_scenario():
    nominal = load_scenario("nominal")
    return dataclasses.replace(nominal, trajectory=Hover((0.0, 0.0, 1.0)),
                               timing=dataclasses.replace(nominal.timing, duration_s=5.0))


def _hover_error(name: str, x0: tuple) -> float:
    """Fly the ideal model (the nominal scenario's vehicle, no disturbance, the law told the
    truth) for 5 s towards hover at (0, 0, 1) from x0, in the compiled engine (physics and
    control at 1 kHz); the final position error [m] (inf if it crashed)."""
    res = fly(name, _hover_scenario(), x0=x0)
    return math.inf if res.metrics["crash"] else float(res.log["err_m"][-1])


def _component(bound: float):
    """A start-state component in [-bound, bound]: no NaN, no infinity, no subnormal, and no
    tiny magnitude (below 1e-6 it is exactly zero: a real state is either off or on)."""
    return st.floats(-bound, bound, allow_nan=False, allow_infinity=False,
                     allow_subnormal=False).map(lambda v: v if abs(v) >= 1e-6 else 0.0)


# the box drawn from: position offset, velocity, (roll, pitch, yaw), Euler rates
_BOX = (0.5,) * 3 + (0.5,) * 3 + (0.3, 0.3, 0.5) + (1.0,) * 3
start_states = st.tuples(*map(_component, _BOX)).filter(
    lambda d: max(abs(v) for v in d) >= 0.01)  # never at (or a hair from) hover
# Final error after 5 s, per law: about 2x the worst over the box, measured on all 4096 of its
# corners (where the worst lies: 1000 uniform draws inside it stay below), bsc 5.02e-6 m,
# absmc 3.57e-4, absmc-ext 3.07e-4, absmc-bias 2.12e-3, pid 2.02e-2 (medians over the corners
# 1.8e-6, 1.0e-4, 8.3e-5, 2.5e-4, 1.2e-2); the same way se3 5.08e-6, l1-se3 4.03e-6,
# absmc-robust 1.79e-3 (medians 2.1e-6, 1.7e-6, 8.8e-4).
HOVER_BOUND_M = {"bsc": 1e-5, "absmc": 7.5e-4, "absmc-ext": 6.5e-4, "absmc-bias": 4.5e-3,
                 "pid": 0.042, "se3": 1e-5, "l1-se3": 8e-6, "absmc-robust": 3.6e-3}
# each law's worst corner, always among the examples: there each law sits at about half its bound
_WORST_CORNERS = ((0.5, 0.5, -0.5, 0.5, 0.5, 0.5, -0.3, 0.3, -0.5, -1.0, 1.0, -1.0),  # bsc
                  (-0.5, -0.5, -0.5, -0.5, -0.5, -0.5, 0.3, -0.3, -0.5, 1.0, -1.0, -1.0),  # absmc
                  (0.5, 0.5, -0.5, 0.5, 0.5, -0.5, -0.3, 0.3, -0.5, -1.0, 1.0, -1.0),  # absmc-ext
                  (-0.5, 0.5, 0.5, -0.5, 0.5, 0.5, -0.3, -0.3, -0.5, -1.0, -1.0, -1.0),  # absmc-bias
                  (0.5, 0.5, 0.5, 0.5, 0.5, 0.5, -0.3, 0.3, -0.5, -1.0, 1.0, -1.0),  # pid
                  (-0.5, -0.5, 0.5, -0.5, -0.5, 0.5, 0.3, -0.3, 0.5, 1.0, -1.0, 1.0),  # se3
                  (0.5, 0.5, -0.5, 0.5, 0.5, 0.5, -0.3, 0.3, 0.5, -1.0, 1.0, 1.0),  # l1-se3
                  (-0.5, 0.5, 0.5, -0.5, 0.5, 0.5, 0.3, -0.3, -0.5, -1.0, -1.0, -1.0))  # absmc-robust


@settings(max_examples=HOVER_EXAMPLES, deadline=None)
@given(d=start_states)
@example(d=_WORST_CORNERS[0])
@example(d=_WORST_CORNERS[1])
@example(d=_WORST_CORNERS[2])
@example(d=_WORST_CORNERS[3])
@example(d=_WORST_CORNERS[4])
@example(d=_WORST_CORNERS[5])
@example(d=_WORST_CORNERS[6])
@example(d=_WORST_CORNERS[7])
def test_every_controller_returns_to_hover_from_many_start_states(d):
    """Within HOVER_BOUND_M of hover after 5 s, each law against its own measured worst.
    (An earlier 12-corner version found that a 0.5 rad yaw error made pid ask for ~7x the yaw
    authority and the vehicle's per-rotor clipping took roll/pitch with it; hence
    RotorModel.shape.)"""
    x0 = (d[0], d[1], 1.0 + d[2], *d[3:])
    for name in NAMES:
        err = _hover_error(name, x0)
        assert err <= HOVER_BOUND_M[name], (name, err, x0)


huge = st.floats(-1e300, 1e300, allow_nan=False, allow_infinity=False)


@settings(max_examples=150, deadline=None)
@given(seq=st.lists(st.tuples(st.builds(State, *[st.tuples(huge, huge, huge)] * 4),
                              st.builds(Reference, *[st.tuples(huge, huge, huge)] * 4, huge, huge, huge)),
                    min_size=1, max_size=6))
def test_finite_but_absurd_inputs_never_give_a_non_finite_command(seq):
    """Overflow inside a law (e.g. a 1e154 rad/s roll rate squared in the rotor model) holds
    the last command, or refuses when there is none: never a NaN or an infinity out."""
    sane = (State((0.0, 0.0, 1.0), (0.0,) * 3, (0.0,) * 3, (0.0,) * 3), Reference((0.0, 0.0, 1.0)))
    for name in NAMES:
        ctrl = make_controller(name, MODEL)
        first = ctrl.update(*sane, 0.01)
        for s, r in seq:
            cmd = ctrl.update(s, r, 0.01)
            vals = (cmd.thrust_n, *cmd.moment_b_nm, *cmd.att_d_euler_rad, *cmd.rate_d_b_rad_s)
            assert all(math.isfinite(v) for v in vals), (name, s, r, cmd)
        assert math.isfinite(first.thrust_n)


def test_a_huge_roll_rate_holds_instead_of_a_nan_yaw_moment():
    for name in NAMES:
        ctrl = make_controller(name, MODEL)
        ok = ctrl.update(State((0.0, 0.0, 1.0), (0.0,) * 3, (0.0,) * 3, (0.0,) * 3), Reference((0.0, 0.0, 1.0)), 0.01)
        cmd = ctrl.update(State((0.0, 0.0, 1.0), (0.0,) * 3, (0.0,) * 3, (1e154, 0.0, 0.0)), Reference((0.0, 0.0, 1.0)), 0.01)
        vals = (cmd.thrust_n, *cmd.moment_b_nm, *cmd.att_d_euler_rad, *cmd.rate_d_b_rad_s)
        assert all(math.isfinite(v) for v in vals), (name, cmd)
        if name != "pid":  # the backstepping laws square the rate (drag, rotor model): overflow
            assert cmd.diag.held and cmd.moment_b_nm == ok.moment_b_nm, (name, cmd)
