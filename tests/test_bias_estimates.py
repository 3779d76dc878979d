"""absmc-bias (controllers/absmc_bias.py): the extended ABSMC with an adaptive bias per axis.
Its law (sign, projection, freezing) and what it must show on the scenarios, against absmc-ext,
through the same path as `quadlink simulate` (docs/paper.md has the numbers)."""
from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest

import controllers
from controllers import make_controller
from controllers.types import Reference, State
from quadlink.base.gains import load_gains
from quadlink.base.metrics import true_drag_targets
from quadlink.offline.scenarios import load_scenario
from quadlink.offline.simulate import simulate

MODEL = controllers.ModelParams()


@functools.lru_cache(maxsize=None)
def run(controller: str, scenario: str):
    return simulate(controller, load_scenario(scenario))


def _rms_mm(controller, scenario):
    return 1000.0 * run(controller, scenario).metrics["steady_rms_error_m"]


def _span(log, key, window, truth):
    """(min, max) of log[key] / truth over the window."""
    y = log[key][window] / truth
    return float(y.min()), float(y.max())


# --------------------------------------------------------------------------- the law


def test_bias_grows_against_a_steady_error_and_the_command_pushes_back():
    """db_hat/dt = +gamma_b S with v = ... - b_hat: held 5 cm below the reference (S < 0),
    b_z goes negative, so the thrust rises over what absmc-ext asks."""
    ctrl = make_controller("absmc-bias", MODEL)
    ext = make_controller("absmc-ext", MODEL)
    s = State((0.0, 0.0, 0.95), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    r = Reference((0.0, 0.0, 1.0))
    for _ in range(300):
        cmd, cmd_ext = ctrl.update(s, r, 1e-3), ext.update(s, r, 1e-3)
    assert not cmd.diag.saturated
    assert cmd.diag.bias[2] < -0.05 and ctrl.status.bias_dot[2] < 0.0
    assert cmd.diag.bias[2] == ctrl.bias[2]
    assert cmd.thrust_n > cmd_ext.thrust_n
    assert ctrl.status.bias_dot[2] == pytest.approx(ctrl.gains.gamma_b_pos_1_s2[2] * cmd.diag.sliding[2])


def test_bias_is_projected_onto_its_bounds():
    g = dataclasses.replace(controllers.AbsmcBiasGains(), gamma_b_pos_1_s2=(1e4, 1e4, 1e4),
                            bias_max_pos_m_s2=(0.1, 0.2, 0.3))
    ctrl = make_controller("absmc-bias", MODEL, g)
    s = State((0.03, -0.03, 1.02), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    for _ in range(200):
        ctrl.update(s, Reference((0.0, 0.0, 1.0)), 1e-3)
    assert ctrl.bias[:3] == pytest.approx((0.1, -0.2, 0.3))
    ctrl.set_gains(dataclasses.replace(g, bias_max_pos_m_s2=(0.05, 0.05, 0.05)))
    assert ctrl.bias[:3] == pytest.approx((0.05, -0.05, 0.05))  # a swap projects too
    ctrl.reset()
    assert ctrl.bias == (0.0,) * 6


@pytest.mark.parametrize("bad", [dict(gamma_b_pos_1_s2=(1.0, -1.0, 1.0)),
                                 dict(bias_max_att_rad_s2=(1.0, float("nan"), 1.0)),
                                 dict(gamma_b_att_1_s2=(1.0, 1.0))])
def test_invalid_bias_gains_are_refused_naming_the_field(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        controllers.AbsmcBiasGains(**bad)


def test_the_paper_controllers_have_no_bias():
    for name in ("bsc", "absmc", "absmc-ext", "pid"):
        m = run(name, "nominal").metrics
        assert m["bias_estimates"] is None
        assert np.all(np.isnan(run(name, "nominal").log["bias_x"]))


# --------------------------------------------------------------------------- the scenarios


def test_disturbed_unknown_drag_at_most_half_of_absmc_ext():
    """Measured: absmc-bias 5.8 mm, absmc-ext 23.7 mm."""
    ext, new = _rms_mm("absmc-ext", "disturbed_unknown_drag"), _rms_mm("absmc-bias", "disturbed_unknown_drag")
    assert not run("absmc-bias", "disturbed_unknown_drag").metrics["diverged"]
    assert new <= 0.5 * ext, (new, ext)


def test_disturbed_unknown_drag_bias_learns_the_constant_part():
    """b_hat x, y against the disturbance's constant part (0.5, -0.4) m/s^2, averaged over
    t >= 20 s (the disturbance's sines move it around that). Measured 0.490, -0.365 (2 % and
    9 % off); held within 15 %."""
    res = run("absmc-bias", "disturbed_unknown_drag")
    w = res.log["t"] >= 20.0
    truth = load_scenario("disturbed_unknown_drag").bias_targets()["position"]
    for key, true in zip(("bias_x", "bias_y"), truth):
        assert abs(float(np.mean(res.log[key][w])) - true) <= 0.15 * abs(true), key


def test_why_no_estimator_fed_by_the_track_can_meet_the_position_rho_check():
    """The scenario itself, not the law, rules the position rho check out on y and z: along
    the reference, the y disturbance's sine is exactly 0.6 y_dot_ref (so the data fit a drag
    of kf/m - 0.6 as well as kf/m plus that sine), and z_dot_ref is a constant after take-off
    (so rho_z z_dot and b_z are one unknown). If the scenario changes, this test says so."""
    from sim_bridge.disturbances import constant_part
    scn = load_scenario("disturbed_unknown_drag")
    d = scn.disturbance()
    b = constant_part(d)
    for t in np.linspace(20.0, scn.timing.duration_s, 401):
        v = scn.trajectory.sample(float(t)).vel_w_m_s
        assert d(float(t))[1] - b[1] == pytest.approx(0.6 * v[1], abs=1e-12)
        assert v[2] == scn.trajectory.sample(20.0).vel_w_m_s[2]


@pytest.mark.xfail(strict=True, reason=(
    "not met (docs/paper.md): on this helix the disturbance's y sine, 0.3 cos 0.5t, equals "
    "0.6 y_dot_ref, so no estimator fed by the track can tell it from -0.6 1/s of drag "
    "(rho_y -> kf/m - 0.6 < 0, held at its bound 0); x's sine beats with x_dot at 0.2 rad/s "
    "(31 s), and z_dot is a constant 0.1 m/s after take-off"))
def test_disturbed_unknown_drag_position_rho_within_25_percent_after_20_s():
    res = run("absmc-bias", "disturbed_unknown_drag")
    w = res.log["t"] >= 20.0
    truth = true_drag_targets(load_scenario("disturbed_unknown_drag"))["position"]
    for key, true in zip(("rho_x", "rho_y", "rho_z"), truth):
        lo, hi = _span(res.log, key, w, true)
        assert 0.75 <= lo and hi <= 1.25, (key, lo, hi)


def test_wind_steady_rms_within_5_mm():
    """Measured: absmc-bias 2.6 mm; absmc-ext 37.5 mm beside it."""
    new, ext = _rms_mm("absmc-bias", "wind"), _rms_mm("absmc-ext", "wind")
    assert new <= 5.0, (new, ext)
    assert new < ext


def test_wind_bias_learns_the_steady_wind_push():
    """kf w / m = (1.03, 0.77) m/s^2, averaged over 10-20 s (before the gust). Measured 1.067,
    0.756 (4 % and 2 % off); held within 8 %."""
    res = run("absmc-bias", "wind")
    t = res.log["t"]
    w = (t >= 10.0) & (t < 20.0)
    truth = res.metrics["true_bias"]["position"]
    for key, true in zip(("bias_x", "bias_y"), truth):
        assert abs(float(np.mean(res.log[key][w])) - true) <= 0.08 * true, key


def test_attitude_excite_roll_and_pitch_rho_within_25_percent_over_the_last_third():
    """Measured: roll 1.003-1.007, pitch 0.987-0.999 of ka/I over t >= 30 s (absmc-ext:
    roll 0.55-0.72, pitch 1.15-1.21); held within 3 % (the name's 25 % is the requirement)."""
    res = run("absmc-bias", "attitude_excite")
    t = res.log["t"]
    w = t >= t[-1] * 2.0 / 3.0
    truth = true_drag_targets(load_scenario("attitude_excite"))["attitude"]
    assert not res.metrics["diverged"]
    for key, true in zip(("rho_phi", "rho_theta"), truth):
        lo, hi = _span(res.log, key, w, true)
        assert 0.97 <= lo and hi <= 1.03, (key, lo, hi)


@pytest.mark.parametrize("read_at, bound", [(1.0, "rho_max_att_1_rad"), (1e-9, "rho_min_att_1_rad")])
def test_attitude_rho_learns_the_hold_timing_when_the_filter_is_read_off_the_middle(read_at, bound):
    """Why filter_read_at is 0.5: read at the end of the control period (the paper laws'
    timing) the attitude layer leads its held command by half a sample, and S gains a term in
    phase with the rates that rho takes for drag; read at the start, it lags by as much. At the
    same adaptation gain both drive roll and pitch rho to a bound over the last third."""
    scn = load_scenario("attitude_excite")
    g = dataclasses.replace(load_gains("absmc-bias"), filter_read_at=read_at)
    res = simulate("absmc-bias", scn, controller=make_controller("absmc-bias", scn.model, g))
    w = res.log["t"] >= res.log["t"][-1] * 2.0 / 3.0
    edge = getattr(g, bound)
    for key in ("rho_phi", "rho_theta"):
        assert np.all(np.abs(res.log[key][w] - edge) <= 0.05 * max(abs(edge), 1.0)), key


def test_filter_read_at_is_validated_naming_the_fix():
    for bad in (0.0, 1.5, float("nan")):
        with pytest.raises(ValueError, match="filter_read_at must be in"):
            controllers.AbsmcBiasGains(filter_read_at=bad)


@pytest.mark.parametrize("scenario", ["nominal", "sensor_noise"])
def test_no_worse_than_absmc_ext_by_more_than_10_percent(scenario):
    """Measured: nominal 0.24 vs 0.30 mm, sensor_noise 7.9 vs 24.2 mm."""
    new, ext = _rms_mm("absmc-bias", scenario), _rms_mm("absmc-ext", scenario)
    assert not run("absmc-bias", scenario).metrics["diverged"]
    assert new <= 1.1 * ext, (new, ext)


def test_bias_estimates_are_in_the_metrics_beside_the_truth():
    m = run("absmc-bias", "wind").metrics
    assert len(m["bias_estimates"]) == 6 and m["true_bias"]["position"][0] > 1.0
    assert set(m["estimates"]) == {"c1_hat", "rho"}  # the paper's keys are unchanged
