"""Wind: drag on the air-relative velocity, F = -kf (v - w), in the reference model, the compiled
physics, both offline engines, the scenario loader and the MAVLink vehicle's config."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from quadlink.base.config import ConfigError
from quadlink.offline.scenarios import load_scenario
from quadlink.offline.simulate import simulate
from sim_bridge import kernel as K
from sim_bridge.disturbances import Constant, StepGust, Sum, constant_part, wind_from_config
from sim_bridge.dynamics import derivative, make_rk4, rk4_step
from sim_bridge.params import VehicleParams
from sim_bridge.physics import Physics

from test_engine import _same_flight

TRUTH = dataclasses.replace(VehicleParams(), kfx_n_s_m=0.25, kfy_n_s_m=0.25, kfz_n_s_m=0.25)
HOVER_U = (TRUTH.mass_kg * TRUTH.g_m_s2, 0.0, 0.0, 0.0, 0.0)


def test_drag_acts_on_the_airspeed_moving_with_the_wind_feels_none():
    w = (2.0, -1.0, 0.5)
    x = (0.0, 0.0, 1.0, *w, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert derivative(0.0, x, HOVER_U, TRUTH, w=w)[3:6] == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    # at rest in the wind: pushed along it by kf w / m
    rest = (0.0, 0.0, 1.0) + (0.0,) * 9
    acc = derivative(0.0, rest, HOVER_U, TRUTH, w=w)[3:6]
    assert acc == pytest.approx(tuple(0.25 * v / TRUTH.mass_kg for v in w), rel=1e-12, abs=1e-12)
    # the angular drag is unchanged by the wind (it acts on body rates, not on the airspeed)
    spin = (0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0, -1.0, 0.5)
    assert derivative(0.0, spin, HOVER_U, TRUTH, w=w)[9:] == derivative(0.0, spin, HOVER_U, TRUTH)[9:]


def test_no_wind_is_the_paper_model_bit_for_bit():
    x = (0.1, -0.2, 1.0, 0.3, -0.4, 0.05, 0.02, -0.01, 0.3, 0.1, -0.2, 0.05)
    assert derivative(0.0, x, HOVER_U, TRUTH) == derivative(0.0, x, HOVER_U, TRUTH, w=(0.0, 0.0, 0.0))
    step = make_rk4(TRUTH)
    assert step(0.0, x, HOVER_U, 1e-3) == step(0.0, x, HOVER_U, 1e-3, wind=Sum([]))


@pytest.mark.parametrize("wind", [Constant((2.0, 1.5, 0.0, 0.0, 0.0, 0.0)),
                                  Sum([Constant((2.0, 1.5, 0.0) + (0.0,) * 3),
                                       StepGust((1.0, 0.0, -0.3) + (0.0,) * 3, 0.0005, 0.0007)]),
                                  lambda t: (1.0 + t, -0.5, 0.2)])
def test_compiled_rk4_with_wind_matches_the_reference(wind):
    """The conformance of make_rk4 (the compiled kernel) with rk4_step, with a wind; a gust
    starting inside the step and a plain Python callable too."""
    step = make_rk4(TRUTH)
    x = (0.1, -0.2, 1.0, 0.3, -0.4, 0.05, 0.02, -0.01, 0.3, 0.1, -0.2, 0.05)
    u = (5.0, 0.01, -0.02, 0.001, 150.0)
    got = step(0.0, x, u, 1e-3, None, wind)
    want = rk4_step(0.0, x, u, TRUTH, 1e-3, None, wind)
    assert got == pytest.approx(want, rel=1e-12, abs=1e-15)
    calm = rk4_step(0.0, x, u, TRUTH, 1e-3)
    assert abs(want[3] - calm[3]) > 1e-5  # the wind changed the step


def test_physics_drifts_downwind_at_the_airspeed_drag():
    """Hovering thrust, a steady 3 m/s wind: the vehicle accelerates along the wind by
    kf w / m at first and tends to the wind's speed (time constant m / kf)."""
    p = Physics(TRUTH, dt_s=1e-3, x0=(0.0, 0.0, 5.0) + (0.0,) * 9,
                wind=wind_from_config({"kind": "constant", "value": [3.0, 0.0, 0.0]}))
    p.set_command(*HOVER_U[:4])
    p.run(0.1)
    assert p.x[3] / 0.1 == pytest.approx(0.25 * 3.0 / TRUTH.mass_kg, rel=0.05)
    p.run(10.0)  # ~5 time constants of m / kf = 1.94 s
    assert p.x[3] == pytest.approx(3.0, rel=0.02)
    assert abs(p.x[4]) < 1e-9


def _wind_scenario(**timing):
    scn = load_scenario("wind")
    return dataclasses.replace(scn, timing=dataclasses.replace(scn.timing, **timing)) if timing else scn


@pytest.mark.parametrize("name", ["bsc", "absmc-bias"])
def test_both_engines_fly_the_wind_alike(name):
    """The compiled engine against the Python loop over Physics, through the gust (20-23 s)
    and with the disturbance clock moved (the wind runs on it too)."""
    scn = _wind_scenario()
    kw = dict(duration_s=3.0, disturbance_t0_s=19.0)
    _same_flight(simulate(name, scn, engine="compiled", **kw), simulate(name, scn, engine="python", **kw))


def test_the_wind_scenario_is_windy_for_every_controller():
    """absmc-ext with the wind: the same flight without it tracks far better (the wind, not
    the scenario's drag, makes the difference)."""
    scn = load_scenario("wind")
    calm = dataclasses.replace(scn, wind_table=None)
    windy = simulate("absmc-ext", scn).metrics["steady_rms_error_m"]
    still = simulate("absmc-ext", calm).metrics["steady_rms_error_m"]
    assert windy > 10.0 * still, (windy, still)


def test_bias_targets_are_the_constant_disturbance_plus_kf_w_over_m():
    scn = load_scenario("wind")
    got = scn.bias_targets()
    m = scn.true_vehicle.mass_kg
    assert got["position"] == pytest.approx([0.25 * 2.0 / m, 0.25 * 1.5 / m, 0.0])
    assert got["attitude"] == [0.0, 0.0, 0.0]
    assert load_scenario("disturbed_unknown_drag").bias_targets()["position"] == pytest.approx([0.5, -0.4, 0.0])
    # gusts and sines are not constant
    assert constant_part(StepGust((1.0,) * 6, 0.0)) == (0.0,) * 6


@pytest.mark.parametrize("table, words", [
    ({"kind": "constant", "value": {"phi": 1.0}}, "wind blows along x, y, z"),
    ({"kind": "constant", "value": [1.0, 2.0]}, "list of 3 numbers"),
    ({"kind": "gust"}, "unknown disturbance kind"),
    ([{"kind": "constant", "value": {"x": 1.0}}, {"kind": "random", "rms": {"x": 0.3}, "seeds": 1}], "seeds"),
])
def test_a_bad_wind_table_is_refused_naming_the_problem(table, words):
    with pytest.raises(ValueError, match=words):
        wind_from_config(table)


def test_a_bad_wind_table_in_a_scenario_names_the_file(tmp_path):
    f = tmp_path / "w.toml"
    f.write_text('[wind]\nkind = "constant"\nvalue = { x = 1.0, psi = 0.1 }\n')
    with pytest.raises(ConfigError, match="w.toml"):
        load_scenario(f)


def test_a_wind_list_of_three_is_x_y_z():
    w = wind_from_config({"kind": "constant", "value": [1.0, -2.0, 0.5]})
    assert w(0.0) == (1.0, -2.0, 0.5, 0.0, 0.0, 0.0)


def test_the_mavlink_vehicle_gets_the_scenarios_wind():
    """`quadlink sim --scenario wind`: the vehicle config carries the wind to its Physics."""
    from quadlink.cli.sim import apply_scenario
    from sim_bridge.vehicle_config import SimConfig
    cfg = apply_scenario(SimConfig(), "wind")
    w = cfg.wind()
    assert w is not None and w(21.0)[:3] == (3.0, 1.5, 0.0) and w(0.0)[:3] == (2.0, 1.5, 0.0)
    assert SimConfig().wind() is None
    p = Physics(cfg.vehicle, dt_s=1e-3, x0=(0.0, 0.0, 5.0) + (0.0,) * 9, wind=w)
    p.set_command(cfg.vehicle.mass_kg * cfg.vehicle.g_m_s2, 0.0, 0.0, 0.0)
    p.run(0.5)
    assert p.x[3] > 0.4 and p.x[4] > 0.3  # blown towards the north-west
    assert math.isfinite(sum(p.x)) and np.all(np.isfinite(p._d[K.D_WIND:]))


@pytest.mark.slow
def test_a_lockstep_mavlink_flight_in_the_wind_matches_the_offline_one(tmp_path):
    """`quadlink sim --scenario wind --lockstep` as a process, absmc-ext flying it over
    MAVLink/UDP with torque setpoints: the steady error agrees with the offline loop started
    where the flight started within 0.05 %. Measured over three runs: 45.48 vs 45.47,
    45.68 vs 45.67, 46.18 vs 46.18 mm (+0.004 to +0.007 %; the start, and so the level, moves
    with the wall-clock preflight). A vehicle whose wind is 30 % weaker than the scenario's
    reads ~20 % lower. The offline figure is held to 40-60 mm so that the wind is seen in both
    loops: without it absmc-ext gets 0.4 mm here."""
    from quadlink.companion.flightlog import CSV_NAME, read_csv
    from quadlink.companion.mission import Outcome
    from quadlink.companion.offboard import fly

    from test_fly_support import fly_config, offline_matched, vehicle_process
    with vehicle_process("wind", lockstep=True) as (_, port):
        cfg = fly_config(port, tmp_path, controller="absmc-ext", scenario="wind",
                         setpoint="torque", rate_hz=100.0, duration_s=20.0)
        res = fly(cfg)
    assert res.outcome is Outcome.COMPLETED, (res.reason, res.events)
    assert res.lockstep and not res.metrics["diverged"]
    log = read_csv(tmp_path / CSV_NAME)
    ref = offline_matched("absmc-ext", "wind", log, rate_hz=100.0, duration_s=20.0)["steady_rms_error_m"]
    steady = res.metrics["steady_rms_error_m"]
    print(f"\nwind lockstep: MAVLink {1e3 * steady:.4f} mm, offline matched {1e3 * ref:.4f} mm, "
          f"{100 * (steady / ref - 1):+.4f} %")
    assert 0.040 < ref < 0.060, ref
    assert abs(steady - ref) <= 5e-4 * ref, (steady, ref)
