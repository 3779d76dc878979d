"""Controllers: conformance of every registry entry, the building blocks, and the closed-loop
claims of the paper on the project's scenarios (docs/paper.md, "The paper's claims").

The closed loop here is a small private harness (sim_bridge.physics at 1 kHz, control at
1 kHz, take-off from the ground at the origin under the helix), so these tests do not depend on
quadlink.offline.simulate. Flights are cached per configuration: each runs once per session.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path

import pytest

import controllers
from controllers import NAMES, REGISTRY, make_controller
from controllers.kernel import DT_MAX_S, DT_MIN_S
from controllers.common import new_command, new_diagnostics, new_reference, new_state
from law_oracles import (CommandFilter, RotorModel, clamp_dt, project, switch,
                         thrust_and_angles)
from controllers.params import ModelParams
from controllers.types import Command, Diagnostics, NonFiniteInput, Reference, State
from quadlink.base.config import ConfigError, build_dataclass, load_toml
from quadlink.base.trajectories import Helix
from sim_bridge.disturbances import SineSum
from sim_bridge.params import VehicleParams
from sim_bridge.physics import Physics

GAINS_TOML = Path(__file__).resolve().parent.parent / "configs" / "controllers.toml"
MODEL = ModelParams()
HOVER_REF = Reference((0.0, 0.0, 1.0))
HOVER_STATE = State((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))

# ---------------------------------------------------------------------------------------------
# closed-loop harness


def disturbance(scale: float):
    """The 'disturbed' scenario's d(t), times `scale`: dx = 0.5 + 0.3 sin 0.7t,
    dy = -0.4 + 0.3 cos 0.5t, dz = 0.3 sin 0.9t [m/s^2], dphi = 0.5 sin 1.3t,
    dtheta = 0.5 cos 1.1t, dpsi = 0.2 sin 0.8t [rad/s^2]."""
    k, h = scale, math.pi / 2
    return SineSum((0.5 * k, -0.4 * k, 0.0, 0.0, 0.0, 0.0),
                   (((0.3 * k, 0.7, 0.0),), ((0.3 * k, 0.5, h),), ((0.3 * k, 0.9, 0.0),),
                    ((0.5 * k, 1.3, 0.0),), ((0.5 * k, 1.1, h),), ((0.2 * k, 0.8, 0.0),)))


UNKNOWN_DRAG = (("kfx_n_s_m", 0.25), ("kfy_n_s_m", 0.25), ("kfz_n_s_m", 0.25),
                ("kax_nm_s2", 5e-3), ("kay_nm_s2", 5e-3), ("kaz_nm_s2", 5e-3))
SCENARIOS = {"nominal": (0.0, ()), "disturbed": (1.0, ()), "unknown_drag": (0.0, UNKNOWN_DRAG),
             "disturbed_unknown_drag": (1.0, UNKNOWN_DRAG)}
RHO_POS_TRUE = 0.25 / 0.486  # kf / m of the unknown_drag truth [1/s]


@dataclasses.dataclass(frozen=True)
class Flight:
    rms_m: float  # steady (t >= t_steady) RMS position error
    max_m: float
    chatter_nm_s: float  # total variation of (u2, u3, u4) per second, t >= t_steady
    crash: str | None
    sat_frac: float
    all_finite: bool
    in_bounds: bool  # every tick's c1_hat / rho inside the gains' bounds
    diag: Diagnostics  # at the end


def _bounds_ok(diag: Diagnostics, g) -> bool:
    checks = []  # (values, lower bounds, upper bounds) of each estimate the controller has
    if diag.c1_hat is not None:
        checks.append((diag.c1_hat, (0.0,) * 6, g.c1_max_pos_m_s2 + g.c1_max_att_rad_s2))
    if diag.rho is not None:
        checks.append((diag.rho, (g.rho_min_pos_1_s,) * 3 + (g.rho_min_att_1_rad,) * 3,
                       (g.rho_max_pos_1_s,) * 3 + (g.rho_max_att_1_rad,) * 3))
    if diag.bias is not None:
        hi = g.bias_max_pos_m_s2 + g.bias_max_att_rad_s2
        checks.append((diag.bias, tuple(-h for h in hi), hi))
    return all(a <= v <= b for vals, lo, hi in checks for v, a, b in zip(vals, lo, hi))


@functools.lru_cache(maxsize=None)
def _helix(n: int) -> tuple:
    ref = Helix()
    return tuple(ref.sample(k * 1e-3) for k in range(n))


@functools.lru_cache(maxsize=None)
def fly(name: str, scenario: str = "nominal", gains=None, *, dist_scale: float | None = None,
        truth: tuple | None = None, model: ModelParams = MODEL, duration_s: float = 30.0,
        t_steady_s: float = 10.0) -> Flight:
    """One flight: physics and control at 1 kHz, from rest on the ground at the origin, under
    the helix. Bounds of the estimates are checked every 10th tick, finiteness every tick."""
    scale, drag = SCENARIOS[scenario]
    scale = scale if dist_scale is None else dist_scale
    drag = drag if truth is None else truth
    vehicle = dataclasses.replace(VehicleParams(), **dict(drag))
    phys = Physics(vehicle, disturbance(scale) if scale else None, dt_s=1e-3)
    ctrl = make_controller(name, model, gains)
    g = ctrl.gains
    n = round(duration_s / 1e-3)
    k_steady = round(t_steady_s / 1e-3)
    refs = _helix(n)
    se2, emax, tv, nsat = 0.0, 0.0, 0.0, 0
    prev = None
    finite = in_bounds = True
    adaptive = name.startswith("absmc")
    cmd = None
    isfinite = math.isfinite
    for k in range(n):
        x = phys.x
        r = refs[k]
        cmd = ctrl.update(State(x[0:3], x[3:6], x[6:9], x[9:12]), r, 1e-3)
        m = cmd.moment_b_nm
        a, w = cmd.att_d_euler_rad, cmd.rate_d_b_rad_s
        if not isfinite(cmd.thrust_n + m[0] + m[1] + m[2] + a[0] + a[1] + w[0] + w[1] + w[2]):
            finite = False
            break
        if adaptive and k % 10 == 0 and in_bounds and not _bounds_ok(cmd.diag, g):
            in_bounds = False
        phys.set_command(cmd.thrust_n, m[0], m[1], m[2])
        if k >= k_steady:
            p = r.pos_w_m
            e2 = (x[0] - p[0]) ** 2 + (x[1] - p[1]) ** 2 + (x[2] - p[2]) ** 2
            se2 += e2
            emax = e2 if e2 > emax else emax
            nsat += cmd.diag.saturated
            if prev is not None:
                tv += abs(m[0] - prev[0]) + abs(m[1] - prev[1]) + abs(m[2] - prev[2])
            prev = m
        phys.step()
        if phys.crash is not None:
            break
    ns = n - k_steady
    done = phys.crash is None and finite
    return Flight(math.sqrt(se2 / ns) if done else math.inf, math.sqrt(emax) if done else math.inf,
                  tv / (duration_s - t_steady_s), phys.crash.reason if phys.crash else None,
                  nsat / ns, finite, in_bounds and _bounds_ok(cmd.diag, g), cmd.diag)


def sign_gains(name: str, **kw):
    return dataclasses.replace(REGISTRY[name][1](), switch="sign", **kw)


# ---------------------------------------------------------------------------------------------
# registry and configuration


def test_registry_lists_the_controllers_with_their_gains():
    assert NAMES == ("bsc", "absmc", "absmc-ext", "absmc-bias", "pid", "se3", "l1-se3",
                     "absmc-robust")
    assert set(REGISTRY) == set(NAMES)
    for name, (cls, gains_cls) in REGISTRY.items():
        ctrl = make_controller(name, MODEL)
        assert isinstance(ctrl, cls)
        assert ctrl.gains == gains_cls()
        assert dataclasses.is_dataclass(gains_cls) and gains_cls.__dataclass_params__.frozen


def test_unknown_controller_name_lists_the_valid_ones():
    with pytest.raises(ValueError) as ei:
        make_controller("lqr", MODEL)
    for name in NAMES:
        assert name in str(ei.value)


def test_wrong_gains_type_is_refused():
    with pytest.raises(TypeError):
        make_controller("bsc", MODEL, controllers.AbsmcGains())
    with pytest.raises(TypeError):  # the extended gains are not plain ABSMC gains
        make_controller("absmc", MODEL, controllers.AbsmcExtGains())


@pytest.mark.parametrize("name", NAMES)
def test_gains_defaults_equal_configs_controllers_toml(name):
    data = load_toml(GAINS_TOML)
    assert set(data) == set(NAMES)
    _, gains_cls = REGISTRY[name]
    fields = {f.name for f in dataclasses.fields(gains_cls)}
    assert set(data[name]) == fields, "every gain is in the file, and nothing else"
    assert build_dataclass(gains_cls, data[name], GAINS_TOML, name) == gains_cls()


def test_unknown_gain_key_is_rejected_by_the_loader():
    with pytest.raises(ConfigError, match="a0_pos"):
        build_dataclass(controllers.BscGains, {"a0_pos": [1.0, 1.0, 1.0]}, GAINS_TOML, "bsc")


@pytest.mark.parametrize("bad", [dict(switch="sgn"), dict(eps_pos_m_s=(0.1, 0.0, 0.1)),
                                 dict(c1_max_pos_m_s2=(0.1, 4.0, 4.0)),
                                 dict(filter_wn_rad_s=0.0)])
def test_invalid_absmc_gains_are_refused(bad):
    with pytest.raises(ValueError):
        controllers.AbsmcGains(**bad)


def test_invalid_rho_bounds_are_refused():
    with pytest.raises(ValueError):
        controllers.AbsmcExtGains(rho_min_pos_1_s=1.0, rho_max_pos_1_s=0.5)


# ---------------------------------------------------------------------------------------------
# conformance of every controller with the common interface


def _some_inputs(n=50):
    ref = Helix()
    out = []
    for k in range(n):
        t = 2.0 + 0.01 * k
        r = ref.sample(t)
        p = r.pos_w_m
        s = State((p[0] + 0.05, p[1] - 0.03, p[2] + 0.02), (0.1, 0.4, 0.0),
                  (0.02, -0.01, 0.01), (0.01, 0.02, -0.01))
        out.append((s, r))
    return out


@pytest.mark.parametrize("name", NAMES)
def test_every_controller_returns_finite_commands_in_the_common_form(name):
    ctrl = make_controller(name, MODEL)
    for s, r in _some_inputs():
        cmd = ctrl.update(s, r, 0.01)
        assert isinstance(cmd, Command) and isinstance(cmd.diag, Diagnostics)
        for vec in (cmd.moment_b_nm, cmd.att_d_euler_rad, cmd.rate_d_b_rad_s):
            assert isinstance(vec, tuple) and len(vec) == 3
        vals = (cmd.thrust_n, *cmd.moment_b_nm, *cmd.att_d_euler_rad, *cmd.rate_d_b_rad_s)
        assert all(isinstance(v, float) and math.isfinite(v) for v in vals)
        assert 0.0 < cmd.thrust_n <= MODEL.thrust_max_n
        assert not cmd.diag.held
    st = ctrl.status
    assert st.name == name and st.updates == 50
    with pytest.raises(dataclasses.FrozenInstanceError):
        st.updates = 0


@pytest.mark.parametrize("name", NAMES)
def test_reset_restores_the_just_constructed_controller(name):
    inputs = _some_inputs()
    fresh = make_controller(name, MODEL)
    expected = [fresh.update(s, r, 0.01) for s, r in inputs]
    ctrl = make_controller(name, MODEL)
    for s, r in reversed(inputs):  # a different history
        ctrl.update(s, r, 0.002)
    ctrl.reset()
    assert ctrl.status.updates == 0
    assert [ctrl.update(s, r, 0.01) for s, r in inputs] == expected


@pytest.mark.parametrize("name", NAMES)
def test_at_the_reference_with_zero_error_the_command_is_hover(name):
    ctrl = make_controller(name, MODEL)
    for _ in range(3):
        cmd = ctrl.update(HOVER_STATE, HOVER_REF, 1e-3)
    assert cmd.thrust_n == pytest.approx(MODEL.mass_kg * MODEL.g_m_s2, rel=1e-12)
    assert max(abs(m) for m in cmd.moment_b_nm) < 1e-12
    assert max(abs(a) for a in cmd.att_d_euler_rad) < 1e-12
    assert max(abs(w) for w in cmd.rate_d_b_rad_s) < 1e-12
    assert not cmd.diag.saturated


def _manual_inputs():
    ref = Helix().sample(1.3)
    s = State((0.3, 0.9, 1.0), (0.1, 0.3, 0.05), (0.02, -0.03, 0.05), (0.1, -0.2, 0.05))
    return s, ref


def _applied_acc(cmd: Command):
    from quadlink.base.frames import rotation_matrix
    r = rotation_matrix(cmd.att_d_euler_rad)
    return tuple(cmd.thrust_n / MODEL.mass_kg * r[i][2] - (MODEL.g_m_s2 if i == 2 else 0.0)
                 for i in range(3))


def _drift(s: State, wr: float = 0.0):
    """f_j of SPEC eq. 8 (everything but u and d), with the model's numbers."""
    m = MODEL
    dphi, dth, dpsi = s.euler_rate_rad_s
    return ((((m.iyy_kg_m2 - m.izz_kg_m2) * dth * dpsi - m.jr_kg_m2 * dth * wr - m.kax_nm_s2 * dphi * abs(dphi)) / m.ixx_kg_m2),
            (((m.izz_kg_m2 - m.ixx_kg_m2) * dphi * dpsi + m.jr_kg_m2 * dphi * wr - m.kay_nm_s2 * dth * abs(dth)) / m.iyy_kg_m2),
            (((m.ixx_kg_m2 - m.iyy_kg_m2) * dphi * dth - m.kaz_nm_s2 * dpsi * abs(dpsi)) / m.izz_kg_m2))


def test_bsc_implements_eq19_and_eq23():
    """On the first update the filter sits on its input (zero desired-angle derivatives), so
    the command can be checked against the printed laws by hand."""
    s, r = _manual_inputs()
    g = controllers.BscGains()
    cmd = make_controller("bsc", MODEL).update(s, r, 1e-3)
    kf = MODEL.drag_over_mass()
    for i, a in enumerate(_applied_acc(cmd)):
        e, de = s.pos_w_m[i] - r.pos_w_m[i], s.vel_w_m_s[i] - r.vel_w_m_s[i]
        a0, a1 = g.a0_pos_1_s[i], g.a1_pos_1_s[i]
        nu = -e - a0 * de + r.acc_w_m_s2[i] - a1 * (de + a0 * e)  # eq. 19
        assert a == pytest.approx(nu + kf[i] * s.vel_w_m_s[i], abs=1e-9)
    f = _drift(s)
    des = cmd.att_d_euler_rad
    for j, (inertia, u) in enumerate(zip(MODEL.inertia, cmd.moment_b_nm)):
        e, de = s.euler_rad[j] - des[j], s.euler_rate_rad_s[j] - (r.yaw_rate_rad_s if j == 2 else 0.0)
        a0, a1 = g.a0_att_1_s[j], g.a1_att_1_s[j]
        nu = -e - a0 * de + (r.yaw_acc_rad_s2 if j == 2 else 0.0) - a1 * (de + a0 * e)  # eq. 23
        assert u == pytest.approx(inertia * (nu - f[j]), rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("name", ["absmc", "absmc-ext"])
def test_absmc_implements_eqs_26_to_31(name):
    s, r = _manual_inputs()
    ctrl = make_controller(name, MODEL)
    g = ctrl.gains
    cmd = ctrl.update(s, r, 1e-3)
    kf = MODEL.drag_over_mass()  # also the initial rho
    c1 = g.c1_init_pos_m_s2 + g.c1_init_att_rad_s2
    eps = g.eps_pos_m_s + g.eps_att_rad_s
    for i, a in enumerate(_applied_acc(cmd)):
        e, de = s.pos_w_m[i] - r.pos_w_m[i], s.vel_w_m_s[i] - r.vel_w_m_s[i]
        sl = g.c0_pos_1_s[i] * e + de
        nu = -e - g.c0_pos_1_s[i] * de + r.acc_w_m_s2[i] - c1[i] * math.tanh(sl / eps[i])  # eq. 26
        assert a == pytest.approx(nu + kf[i] * s.vel_w_m_s[i], abs=1e-9)
        assert cmd.diag.sliding[i] == pytest.approx(sl)
    f = _drift(s)
    des = cmd.att_d_euler_rad
    for j, (inertia, u) in enumerate(zip(MODEL.inertia, cmd.moment_b_nm)):
        e, de = s.euler_rad[j] - des[j], s.euler_rate_rad_s[j] - (r.yaw_rate_rad_s if j == 2 else 0.0)
        sl = g.c0_att_1_s[j] * e + de
        nu = (-e - g.c0_att_1_s[j] * de + (r.yaw_acc_rad_s2 if j == 2 else 0.0)
              - c1[3 + j] * math.tanh(sl / eps[3 + j]))  # eq. 31
        assert u == pytest.approx(inertia * (nu - f[j]), rel=1e-9, abs=1e-12)
    assert ctrl.status.c1_hat_dot == pytest.approx(  # eq. 27: r |S|
        tuple(rr * abs(x) for rr, x in zip(g.r_pos_1_s2 + g.r_att_1_s2, cmd.diag.sliding)))
    if name == "absmc-ext":  # eqs. 33, 38: -gamma S w, w = q_dot (position), q_dot|q_dot| (attitude)
        w = s.vel_w_m_s + tuple(q * abs(q) for q in s.euler_rate_rad_s)
        gam = g.gamma_pos_1_m2 + g.gamma_att_s2_rad4
        assert ctrl.status.rho_dot == pytest.approx(
            tuple(-gg * x * ww for gg, x, ww in zip(gam, cmd.diag.sliding, w)))


# ---------------------------------------------------------------------------------------------
# non-finite input (SPEC departure 8)

NAN = float("nan")
INF = float("inf")


def _bad_inputs():
    s, r = HOVER_STATE, HOVER_REF
    return [
        (dataclasses.replace(s, pos_w_m=(NAN, 0.0, 1.0)), r, "state.pos_w_m"),
        (dataclasses.replace(s, euler_rate_rad_s=(0.0, INF, 0.0)), r, "state.euler_rate_rad_s"),
        (s, dataclasses.replace(r, acc_w_m_s2=(0.0, -INF, 0.0)), "reference.acc_w_m_s2"),
        (s, dataclasses.replace(r, yaw_rad=NAN), "reference.yaw_rad"),
    ]


@pytest.mark.parametrize("name", NAMES)
def test_non_finite_input_without_an_earlier_command_raises_naming_the_field(name):
    for s, r, field in _bad_inputs():
        ctrl = make_controller(name, MODEL)
        with pytest.raises(NonFiniteInput, match=field.replace(".", r"\.")):
            ctrl.update(s, r, 1e-3)
        assert ctrl.status.updates == 0


@pytest.mark.parametrize("name", NAMES)
def test_non_finite_input_holds_the_last_safe_command_and_changes_nothing(name):
    inputs = _some_inputs(10)
    ref_ctrl = make_controller(name, MODEL)
    expected = [ref_ctrl.update(s, r, 1e-3) for s, r in inputs]
    ctrl = make_controller(name, MODEL)
    for i, (s, r) in enumerate(inputs):
        got = ctrl.update(s, r, 1e-3)
        assert got == expected[i]
        for bs, br, _ in _bad_inputs():
            held = ctrl.update(bs, br, 1e-3)
            assert held.diag.held
            assert dataclasses.replace(held, diag=dataclasses.replace(held.diag, held=False)) == expected[i]
            assert ctrl.status.held
    # a NaN after reset raises again: there is no safe command any more
    ctrl.reset()
    with pytest.raises(NonFiniteInput):
        ctrl.update(*_bad_inputs()[0][:2], 1e-3)


@pytest.mark.parametrize("name", NAMES)
def test_absurd_but_finite_input_does_not_produce_a_non_finite_command(name):
    ctrl = make_controller(name, MODEL)
    ctrl.update(HOVER_STATE, HOVER_REF, 1e-3)
    huge = State((1e200, -1e200, 1e200), (1e200, 1e200, -1e200), (0.1, 0.1, 0.1), (1e160, 1e160, 1e160))
    cmd = ctrl.update(huge, HOVER_REF, 1e-3)
    vals = (cmd.thrust_n, *cmd.moment_b_nm, *cmd.att_d_euler_rad, *cmd.rate_d_b_rad_s)
    assert all(math.isfinite(v) for v in vals)


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("dt", [0.0, -1.0, NAN, INF, 1e-9, 5.0])
def test_any_dt_is_clamped_and_gives_a_finite_command(name, dt):
    ctrl = make_controller(name, MODEL)
    for s, r in _some_inputs(5):
        cmd = ctrl.update(s, r, dt)
    assert all(math.isfinite(v) for v in (cmd.thrust_n, *cmd.moment_b_nm, *cmd.rate_d_b_rad_s))
    assert DT_MIN_S <= ctrl.status.dt_s <= DT_MAX_S


def test_clamp_dt_follows_px4s_range():
    assert clamp_dt(1e-3) == 1e-3
    assert clamp_dt(0.0) == clamp_dt(NAN) == clamp_dt(-1.0) == DT_MIN_S
    assert clamp_dt(1.0) == clamp_dt(INF) == DT_MAX_S


# ---------------------------------------------------------------------------------------------
# building blocks


def test_switch_tanh_and_sign():
    assert switch(0.3, 0.1, "tanh") == pytest.approx(math.tanh(3.0))
    assert switch(0.3, 1.0, "tanh") == pytest.approx(math.tanh(0.3))  # eps = 1: the literal tanh(S)
    assert (switch(0.3, 0.1, "sign"), switch(-1e-9, 0.1, "sign"), switch(0.0, 0.1, "sign")) == (1.0, -1.0, 0.0)
    with pytest.raises(ValueError, match="tanh, sign"):
        switch(0.3, 0.1, "sat")


def test_project_clips_onto_the_bounds():
    assert (project(-1.0, 0.0, 2.0), project(1.0, 0.0, 2.0), project(3.0, 0.0, 2.0)) == (0.0, 1.0, 2.0)


def test_thrust_and_angles_limits():
    m, g, tmax, tt = MODEL.mass_kg, MODEL.g_m_s2, MODEL.thrust_max_n, math.tan(MODEL.tilt_max_rad)
    u1, phi, th, sat = thrust_and_angles(0.0, 0.0, 0.0, 0.0, m, g, tmax, tt)
    assert (u1, phi, th, sat) == (pytest.approx(m * g), 0.0, 0.0, False)
    _, phi, th, sat = thrust_and_angles(50.0, -50.0, 0.0, 0.3, m, g, tmax, tt)  # tilt limited
    assert sat and math.acos(math.cos(phi) * math.cos(th)) == pytest.approx(MODEL.tilt_max_rad)
    u1, phi, th, sat = thrust_and_angles(0.0, 0.0, 100.0, 0.0, m, g, tmax, tt)  # thrust limited
    assert sat and u1 == pytest.approx(tmax)
    u1, phi, th, sat = thrust_and_angles(1.0, 0.0, -30.0, 0.0, m, g, tmax, tt)  # v3 + g > 0 kept
    assert sat and u1 > 0.0 and abs(th) <= MODEL.tilt_max_rad + 1e-12


def test_command_filter_is_critically_damped_and_its_derivatives_are_consistent():
    f = CommandFilter(50.0)
    f.update(0.0, 0.0, 1e-3)
    xs, vs = [], []
    for _ in range(400):
        x, v, a, x2, v2, a2 = f.update(0.2, -0.1, 1e-3)
        xs.append(x)
        vs.append(v)
    assert max(xs) <= 0.2 + 1e-12, "no overshoot"
    assert xs[-1] == pytest.approx(0.2, abs=1e-6) and x2 == pytest.approx(-0.1, abs=1e-6)
    for k in range(1, 100):  # v is the derivative of x
        assert (xs[k] - xs[k - 1]) / 1e-3 == pytest.approx(0.5 * (vs[k] + vs[k - 1]), rel=2e-2, abs=1e-4)
    with pytest.raises(ValueError):
        CommandFilter(0.0)


def test_rotor_model_omega_r_matches_the_vehicle_mixer():
    from sim_bridge.mixer import mix
    rm = RotorModel(MODEL)
    for u in [(4.77, 0.0, 0.0, 0.0), (5.5, 0.05, -0.03, 0.01), (4.0, -0.1, 0.2, -0.02), (19.0, 0.3, 0.0, 0.0)]:
        wr, sat = rm.omega_r(*u)
        (_, _, _, _, wr_vehicle), sat_vehicle = mix(*u, VehicleParams())
        assert wr == pytest.approx(wr_vehicle, abs=1e-9)
        assert sat == sat_vehicle


def test_without_rotor_limits_nothing_is_cut_or_flagged_but_omega_r_is_the_same_where_in_range():
    """ModelParams.rotor_limits False (the autopilot allocates, its rotors are not the model's):
    a moment beyond the model rotors' range is neither cut nor counted as saturation."""
    free = RotorModel(dataclasses.replace(MODEL, rotor_limits=False))
    rm = RotorModel(MODEL)
    big = (4.0, 0.6, -0.4, 0.05)  # far beyond what these rotors give beside 4 N
    assert rm.shape(*big)[2] and rm.omega_r(*big)[1]
    u4, wr, sat = free.shape(*big)
    assert (u4, sat) == (big[3], False) and not free.omega_r(*big)[1] and math.isfinite(wr)
    ok = (5.5, 0.05, -0.03, 0.01)
    assert free.shape(*ok) == rm.shape(*ok) and free.omega_r(*ok) == rm.omega_r(*ok)


def test_fast_constructors_build_the_same_frozen_objects():
    d = new_diagnostics((0.1,) * 6, (0.2,) * 6, None, True, False)
    assert d == Diagnostics((0.1,) * 6, (0.2,) * 6, None, True, False)
    c = new_command(1.0, (0.1, 0.2, 0.3), (0.0, 0.1, 0.2), (1.0, 2.0, 3.0), d)
    assert c == Command(1.0, (0.1, 0.2, 0.3), (0.0, 0.1, 0.2), (1.0, 2.0, 3.0), d)
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.thrust_n = 2.0
    st = new_state((1.0, 2.0, 3.0), (0.1, 0.2, 0.3), (0.01, 0.02, 0.03), (0.4, 0.5, 0.6))
    assert st == State((1.0, 2.0, 3.0), (0.1, 0.2, 0.3), (0.01, 0.02, 0.03), (0.4, 0.5, 0.6))
    r = new_reference((1.0, 2.0, 3.0), (0.1, 0.2, 0.3), (0.0, 0.1, 0.0), (0.0, 0.0, 0.1), 0.5, 0.1, 0.01)
    assert r == Reference((1.0, 2.0, 3.0), (0.1, 0.2, 0.3), (0.0, 0.1, 0.0), (0.0, 0.0, 0.1), 0.5, 0.1, 0.01)
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.yaw_rad = 2.0


# ---------------------------------------------------------------------------------------------
# adaptive laws, projection and freezing (SPEC departure 7)


def _lagging_state(ref: Reference, lag_m: float) -> State:
    """The vehicle behind the reference along its velocity: what more drag than believed does."""
    p, v = ref.pos_w_m, ref.vel_w_m_s
    sp = math.hypot(v[0], v[1])
    ux, uy = v[0] / sp, v[1] / sp
    return State((p[0] - lag_m * ux, p[1] - lag_m * uy, p[2]), (0.8 * v[0], 0.8 * v[1], v[2]),
                 (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def test_drag_estimates_move_toward_more_drag_when_the_vehicle_lags():
    """dr/dt = -gamma S q_dot (eq. 33): lagging along the velocity means S q_dot < 0, so rho
    (the drag the controller believes in) grows, toward the truth."""
    ctrl = make_controller("absmc-ext", MODEL)
    ref = Helix().sample(1.0)
    rho0 = ctrl.rho
    for _ in range(200):
        cmd = ctrl.update(_lagging_state(ref, 0.02), ref, 1e-3)
    assert not cmd.diag.saturated
    moved = [ctrl.rho[i] - rho0[i] for i in range(2)]
    v = ref.vel_w_m_s
    for i in range(2):
        if abs(v[i]) > 0.05:
            assert moved[i] > 0.0
    assert all(d >= 0.0 for d in ctrl.status.c1_hat_dot)  # eq. 27: c1_hat never decreases


def test_drag_estimates_converge_near_the_truth_in_closed_loop():
    f = fly("absmc-ext", "unknown_drag")
    rho = f.diag.rho
    for i in range(3):  # measured 0.499, 0.506, 0.512 against 0.514 (within 3 %)
        assert abs(rho[i] - RHO_POS_TRUE) <= 0.06 * RHO_POS_TRUE, (i, rho)


def test_projection_holds_even_with_tight_bounds_and_fast_adaptation():
    g = dataclasses.replace(controllers.AbsmcExtGains(), gamma_pos_1_m2=(1e4,) * 3,
                            gamma_att_s2_rad4=(1e4,) * 3, rho_max_pos_1_s=0.05, rho_max_att_1_rad=0.2,
                            r_pos_1_s2=(50.0,) * 3, c1_max_pos_m_s2=(1.0,) * 3)
    f = fly("absmc-ext", "disturbed_unknown_drag", g, duration_s=12.0)
    assert f.all_finite and f.in_bounds and f.crash is None
    assert max(f.diag.c1_hat[:3]) == pytest.approx(1.0)  # it got to the bound and stayed


@pytest.mark.parametrize("name", ["absmc", "absmc-ext", "absmc-bias"])
def test_adaptation_freezes_while_thrust_or_tilt_is_saturated(name):
    ctrl = make_controller(name, MODEL)
    far = State((-30.0, 20.0, -5.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    before = (ctrl.c1_hat, ctrl.rho, getattr(ctrl, "bias", None))
    for _ in range(50):
        cmd = ctrl.update(far, HOVER_REF, 1e-3)
        assert cmd.diag.saturated
    assert (ctrl.c1_hat, ctrl.rho, getattr(ctrl, "bias", None)) == before
    assert set(ctrl.status.c1_hat_dot) == {0.0}


# ---------------------------------------------------------------------------------------------
# the paper's claims on the scenarios (acceptance criteria of the controllers' defaults). Each
# claim as the paper states it, and every flight it uses within MARGIN (1.1x) its measured steady
# RMS (this harness is deterministic: the figures repeat to the last digit; the margin is for
# other machines and compilers), so that one law 10 % worse fails even where a ratio between
# two laws would still hold.

MARGIN = 1.1
HARNESS_RMS_MM = {("bsc", "nominal"): 0.551, ("absmc", "nominal"): 0.333, ("absmc-ext", "nominal"): 0.303,
                  ("bsc", "disturbed"): 71.86, ("absmc", "disturbed"): 26.37,
                  ("absmc", "unknown_drag"): 11.50, ("absmc-ext", "unknown_drag"): 0.362,
                  ("absmc-ext", "disturbed_unknown_drag"): 23.66}


def _tracks(f: Flight, name: str, scenario: str) -> None:
    measured = HARNESS_RMS_MM[name, scenario]
    assert f.crash is None and f.all_finite, (name, scenario, f.crash)
    assert f.rms_m <= 1e-3 * MARGIN * measured, (name, scenario, 1e3 * f.rms_m, measured)


@pytest.mark.parametrize("name", ["bsc", "absmc", "absmc-ext"])
def test_c1_nominal_tracking_error_is_millimetric(name):
    """Steady RMS <= 5 mm on nominal, and within MARGIN of the measured bsc 0.55, absmc 0.33,
    absmc-ext 0.30 mm."""
    f = fly(name, "nominal")
    assert f.rms_m <= 5e-3, f
    _tracks(f, name, "nominal")


def test_c2_absmc_rejects_the_disturbance_at_least_twice_as_well_as_bsc():
    """Ratio <= 0.5. Measured: absmc 26.4 mm, bsc 71.9 mm (ratio 0.37). Caveat: inside the
    boundary layer ABSMC is a linear law of gain K = c1_hat / eps, and its edge here is that
    K adapts upward; BSC with the same end-of-flight linear gain (a0 = 2, a1 = 17.5) gets
    19.9 mm."""
    a, b = fly("absmc", "disturbed"), fly("bsc", "disturbed")
    assert a.rms_m <= 0.5 * b.rms_m, (a.rms_m, b.rms_m)
    _tracks(a, "absmc", "disturbed")
    _tracks(b, "bsc", "disturbed")


def test_c3_extended_absmc_beats_absmc_with_unknown_drag():
    """Ratio <= 0.5. Measured: absmc-ext 0.36 mm, absmc 11.5 mm (ratio 0.03)."""
    e, a = fly("absmc-ext", "unknown_drag"), fly("absmc", "unknown_drag")
    assert e.rms_m <= 0.5 * a.rms_m, (e.rms_m, a.rms_m)
    _tracks(e, "absmc-ext", "unknown_drag")
    _tracks(a, "absmc", "unknown_drag")


def test_extended_absmc_tracks_within_3_cm_with_disturbance_and_unknown_drag():
    """<= 30 mm. Measured 23.7 mm (21 % margin)."""
    f = fly("absmc-ext", "disturbed_unknown_drag")
    assert f.crash is None and f.rms_m <= 0.030, f
    _tracks(f, "absmc-ext", "disturbed_unknown_drag")


@pytest.mark.parametrize("name, scenario, measured", [("absmc", "disturbed", 1.0057),
                                                       ("absmc-ext", "nominal", 1.714)])
def test_c4_sign_chatters_ten_times_more_than_tanh_at_similar_tracking(name, scenario, measured):
    """switch = "sign" (attitude layer; the position layer keeps tanh, sign_in_position =
    false). Measured: chattering 472-478 N m/s against 0.0000-0.0037, RMS 0.520 vs 0.303 mm
    (absmc-ext nominal: the sign law's ripple is the error there) and 26.52 vs 26.37 mm (absmc
    disturbed). The sign / tanh ratio is held within 1.2x its measured value (and >= 0.97)."""
    t = fly(name, scenario)
    s = fly(name, scenario, sign_gains(name))
    assert s.crash is None
    assert s.chatter_nm_s >= 10.0 * t.chatter_nm_s, (s.chatter_nm_s, t.chatter_nm_s)
    _tracks(t, name, scenario)
    assert 0.97 <= s.rms_m / t.rms_m <= 1.2 * measured, (s.rms_m, t.rms_m)  # similar tracking


# ---------------------------------------------------------------------------------------------
# robustness grid: disturbance 0..2x, drag 1x..500x, model mass +-20 %

D = VehicleParams()


def _drag(factor: float) -> tuple:
    return tuple((k, getattr(D, k) * factor) for k in
                 ("kfx_n_s_m", "kfy_n_s_m", "kfz_n_s_m", "kax_nm_s2", "kay_nm_s2", "kaz_nm_s2"))


GRID = [(k, dr, mf) for k in (0.0, 2.0) for dr in (1.0, 500.0) for mf in (0.8, 1.2)]
# steady max error [mm] measured at each grid point, in GRID's order (deterministic flights)
GRID_MAX_MM = {
    "bsc":        (245.3, 163.6, 255.8, 159.7, 372.7, 231.3, 376.2, 220.5),
    "absmc":      (52.12, 49.66, 56.76, 51.10, 92.27, 70.92, 91.83, 67.15),
    "absmc-ext":  (49.36, 49.09, 51.65, 48.48, 89.73, 72.39, 85.42, 63.17),
    "absmc-bias": (0.412, 0.607, 1.297, 2.122, 41.31, 14.07, 24.07, 12.92),
    "pid":        (7.297, 5.335, 42.18, 27.46, 142.3, 87.19, 122.9, 72.09),
    "se3":        (196.3, 196.3, 204.6, 191.7, 297.2, 278.2, 300.4, 264.6),
    "l1-se3":     (2.270, 1.953, 4.743, 4.584, 18.56, 18.91, 18.30, 16.60),
    "absmc-robust": (52.07, 54.60, 52.01, 54.07, 102.5, 82.01, 92.76, 71.46),
}


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("scale, drag, mass_factor", GRID)
def test_robustness_grid_no_divergence_estimates_in_bounds_finite(name, scale, drag, mass_factor):
    """16 s flights from the ground, steady from 10 s; the steady max error within MARGIN of what
    each law achieves at each point (GRID_MAX_MM: worst bsc 0.38 m -- no integral action, the
    20 % mass error alone costs 0.16-0.26 m --, absmc/-ext 0.09, pid 0.14, absmc-bias 0.04 m)."""
    f = fly(name, "nominal", dist_scale=scale, truth=_drag(drag),
            model=dataclasses.replace(MODEL, mass_kg=MODEL.mass_kg * mass_factor), duration_s=16.0)
    assert f.crash is None, f.crash
    assert f.all_finite and f.in_bounds
    measured = GRID_MAX_MM[name][GRID.index((scale, drag, mass_factor))]
    assert f.max_m <= 1e-3 * MARGIN * measured, (1e3 * f.max_m, measured)
