"""The identification fits (quadlink.ident.fits) on synthetic signals whose truth is known, and
the profile's loader (quadlink.ident.profile): every bad input stops naming file, key and fix."""
from __future__ import annotations

import math

import numpy as np
import pytest

from quadlink.base.config import ConfigError
from quadlink.ident import fits as F
from quadlink.ident import profile as P


def _response(t, u, delay, tau, tau2=0.0, gain=1.0, offset=0.0):
    g, ug = F.held_on_grid(t, u)
    x = F.lag_filter(ug, np.array([tau]))[0]
    if tau2:
        x = F.lag_filter(x, np.array([tau2]))[0]
    pos = np.rint((t - g[0]) / F.GRID_S).astype(int) - int(round(delay / F.GRID_S))
    return gain * x[np.clip(pos, 0, None)] + offset


def _pulses(seed=1, n=60):
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, n * 0.1, 0.01)
    return t, np.repeat(rng.choice([-0.5, 0.5], n), 10)


@pytest.mark.parametrize("delay,tau", [(0.0, 0.04), (0.035, 0.041), (0.08, 0.02)])
def test_first_order_delay_and_lag_recovered(delay, tau):
    t, u = _pulses()
    y = _response(t, u, delay, tau, gain=0.97, offset=0.01)
    f = F.fit_lag(t, u, y, "roll")
    assert abs(f.delay_s - delay) <= 0.001 and abs(f.tau_s - tau) <= 0.02 * tau, f
    assert f.order == 1 and f.quality.r2 > 0.999 and f.quality.samples > 500


def test_two_lags_fitted_as_second_order():
    t, u = _pulses()
    y = _response(t, u, 0.0, 0.041, tau2=0.03)
    f = F.fit_lag(t, u, y, "pitch")
    assert f.order == 2 and abs(f.lag_s - 0.071) <= 0.005 and f.delay_s <= 0.005, f


def test_an_autopilots_input_shaping_is_fitted_as_a_slew_before_the_loop():
    """ArduCopter slews a rate setpoint at ATC_ACCEL_*_MAX before its rate loop: the answer to
    a pulse pair is then a ramp. Told the slew, the fit finds the loop's own delay and lag;
    as a plain delayed lag it reads the slewing as extra delay (yaw on ArduCopter SITL: refused)."""
    t, u = _pulses(n=80)
    accel = 4.71  # rad/s^2: ArduCopter's default ATC_ACCEL_Y_MAX, 27000 centi-deg/s^2
    g, ug = F.held_on_grid(t, u)
    x = F.lag_filter(F.slewed(ug, accel), np.array([0.03]))[0]  # on the 1 ms grid, 10 ms late
    y = x[np.clip(np.rint((t - g[0]) / F.GRID_S).astype(int) - 10, 0, None)]
    f = F.fit_lag(t, u, y, "yaw", accel_max=accel)
    assert abs(f.delay_s - 0.01) <= 0.002 and abs(f.tau_s - 0.03) <= 0.003 and f.quality.r2 > 0.99, f
    with pytest.raises(F.FitRefused, match=r"^yaw: the delay-and-lag model explains R\^2"):
        F.fit_lag(t, u, y, "yaw")


def test_the_shaping_limits_are_read_from_the_autopilot():
    from types import SimpleNamespace
    from quadlink.companion.identify import rate_accel_limits
    from quadlink.companion.profiles import ARDUPILOT, PX4

    def ms(profile, **served):
        return SimpleNamespace(profile=profile, param=served.get)
    ac = dict(ATC_ACCEL_R_MAX=110000.0, ATC_ACCEL_P_MAX=110000.0, ATC_ACCEL_Y_MAX=27000.0)
    got = rate_accel_limits(ms(ARDUPILOT, ATC_RATE_FF_ENAB=1.0, **ac))
    assert got == pytest.approx({"roll": math.radians(1100.0), "pitch": math.radians(1100.0),
                                 "yaw": math.radians(270.0)})
    assert rate_accel_limits(ms(ARDUPILOT, ATC_RATE_FF_ENAB=0.0, **ac)) == {}  # no shaping
    assert rate_accel_limits(ms(ARDUPILOT, ATC_ACCEL_Y_MAX=0.0)) == {}  # 0: off; unserved: none
    assert rate_accel_limits(ms(PX4, MC_ROLLRATE_MAX=220.0)) == {}


def test_an_axis_that_does_not_answer_is_refused_by_name():
    t, u = _pulses()
    with pytest.raises(F.FitRefused, match=r"^yaw: .*does not respond"):
        F.fit_lag(t, u, 0.05 * _response(t, u, 0.01, 0.04), "yaw")
    with pytest.raises(F.FitRefused, match="^roll: the command was not excited"):
        F.fit_lag(t, np.zeros_like(u), _response(t, u, 0.01, 0.04), "roll")


def test_drag_from_constant_velocity_legs():
    rng = np.random.default_rng(3)
    v = np.concatenate([np.full(200, 0.8), np.full(200, -0.8), np.zeros(200)])
    a_meas = rng.normal(0, 0.01, len(v))
    push = 0.37 * v + 0.02 + a_meas + rng.normal(0, 0.005, len(v))
    d = F.fit_drag(v, push, a_meas, "x")
    assert abs(d.per_s - 0.37) < 0.01 and abs(d.bias_m_s2 - 0.02) < 0.005
    with pytest.raises(F.FitRefused, match="^drag y: no constant-velocity leg"):
        F.fit_drag(np.zeros(200), push[:200], a_meas[:200], "y")


def test_band_rms_splits_a_sum_of_sines():
    t = np.arange(0.0, 100.0, 0.01)
    x = 0.1 * np.sin(2 * math.pi * 0.05 * t) + 0.02 * np.sin(2 * math.pi * 3.0 * t)
    low, mid, high = F.band_rms(t, x)
    assert abs(low - 0.1 / math.sqrt(2)) < 0.01 and mid < 0.005 and abs(high - 0.02 / math.sqrt(2)) < 0.002


def test_fits_take_a_real_time_loop_repeating_telemetry_rows():
    """A loop at 100 Hz over 50 Hz telemetry (ArduCopter SITL, or the bundled vehicle without
    lockstep) logs each message in two rows with the same stamp. The derivatives are taken over
    the distinct stamps: a zero time step made them NaN, and the thrust fit was refused with
    "8 usable samples" after a completed mission."""
    t, du = _pulses(n=80)
    hover, gain = 0.3, 33.0
    u = hover + 0.1 * du
    a = _response(t, u, 0.02, 0.03, gain=gain, offset=-gain * hover)
    vz = np.concatenate(([0.0], np.cumsum(0.5 * (a[1:] + a[:-1]) * 0.01)))
    rows = lambda x: np.repeat(x[::2], 2)  # noqa: E731  (each 20 ms message in two rows)
    tv, thrust, vzr = rows(t), rows(u), rows(vz)
    th = F.fit_thrust(tv, thrust, np.zeros((len(tv), 3)), vzr, gain * hover)
    assert abs(th.hover_thrust - hover) < 0.01 and th.lag.quality.r2 > 0.9, th
    pos = np.column_stack([np.cumsum(vzr) * 0.005] * 3)
    est = F.fit_estimate(tv, pos, np.column_stack([vzr] * 3))
    assert np.isfinite([est.velocity_rms_m_s, est.wander_rms_m, *est.wander_bands_m]).all(), est
    assert est.samples == len(tv) // 2


def test_a_steady_velocity_disagreement_is_not_counted_as_wander():
    """Without a truth the wander is the position against the integrated velocity; a velocity
    off by a steady 24 mm/s (ArduCopter SITL) integrates to a ramp that is the velocity's bias
    (velocity_slow), not the position's wander."""
    t = np.arange(0.0, 64.0, 0.02)
    wiggle = 0.005 * np.sin(2 * math.pi * 0.5 * t)
    vel = np.column_stack([0.3 * np.cos(0.2 * t), np.zeros_like(t), np.zeros_like(t)])
    pos = np.column_stack([1.5 * np.sin(0.2 * t), np.zeros_like(t), np.zeros_like(t)])
    pos = pos + np.column_stack([0.024 * t + wiggle] * 3)
    est = F.fit_estimate(t, pos, vel)
    assert est.source == "velocity" and est.velocity_slow_m_s > 0.03
    assert abs(est.wander_rms_m - math.sqrt(3) * 0.005 / math.sqrt(2)) < 0.002, est


@pytest.mark.parametrize("slow,blend", [(0.024, 1.0), (0.012, 1.0), (0.005, 0.0), (0.0001, 0.0)])
def test_a_slow_velocity_disagreement_chooses_the_velocity_blend(slow, blend):
    """ArduCopter 4.7 SITL's velocity is off its position by a steady 24 mm/s: absmc-ext
    settled 12 mm off (20.6 mm steady RMS), 8.0 mm with the blend. The bundled vehicle's
    velocity is its position's exact derivative (0.1 mm/s): no blend."""
    from quadlink.companion.identify import loop_choices
    q = F.Quality(0.99, 0.05, 500)
    lag = F.LagFit(0.015, 0.022, 0.0, 1.0, 0.0, q)
    drag = {a: F.DragFit(0.27, 0.01, 0.4, q) for a in "xyz"}
    est = F.EstimateFit(0.004, 0.027, slow, 0.01, (0.008, 0.008, 0.001), "velocity", 3000)
    fits = dict(roll=lag, pitch=lag, estimate=est, drag=drag, link_s=0.012,
                thrust=F.ThrustFit(0.366, 27.0, lag))
    assert loop_choices(fits, False, {}).velocity_from_position_s == blend


def _profile() -> P.Profile:
    ax = P.Axis(0.03, 0.04, 0.0, 1.0, 3.8, "MC_ROLLRATE_MAX", 0.99, 0.05, 500)
    return P.Profile(P.Provenance(autopilot="PX4", version="1.15.4", date="2026-12-24T18:00:00Z",
                                  quadlink="0", controller="pid", offboard_s=60.0, max_distance_m=0.9),
                     P.Hover(0.25, 39.2, 0.03, 0.03, 0.99, 0.05, 700), ax, ax, ax,
                     P.Drag(0.1, 0.1, 0.1, 0.0, 0.0, 0.0, 0.44, 0.9, 0.9, 0.9, 1950),
                     P.Estimate(0.0, 0.01, 0.001, 0.05, 0.04, 0.02, 0.01, "truth", 6000),
                     P.Loop(0.03, 0.04, 0.0, 0.0, 0.0, 0.25, False, 3.8))


def test_profile_round_trip(tmp_path):
    path = tmp_path / "p.toml"
    P.write_profile(_profile(), path, header="test")
    assert P.load_profile(path) == _profile()


@pytest.mark.parametrize("edit,match", [
    (lambda s: s.replace("tau2_s = 0.0", "tau2_s = 0.0\nspeed = 1.0", 1), r"p\.toml:\d+: key 'roll\.speed': unknown key"),
    (lambda s: s.replace("thrust = 0.25", "thrust = nan"), r"p\.toml:\d+: key 'hover\.thrust': must be finite"),
    (lambda s: s.replace("delay_s = 0.03", "delay_s = -0.01", 1), r"key 'hover\.delay_s': .*negative.*run `quadlink identify` again"),
    (lambda s: s.replace("[estimate]", "[estimat]"), r"unknown table \(did you mean 'estimate'\?\)"),
    (lambda s: s.replace("samples = 700\n", ""), r"key 'hover\.samples' is missing"),
])
def test_bad_profiles_name_file_key_and_fix(tmp_path, edit, match):
    path = tmp_path / "p.toml"
    P.write_profile(_profile(), path)
    path.write_text(edit(path.read_text()))
    with pytest.raises(ConfigError, match=match):
        P.load_profile(path)


def test_a_profile_from_another_autopilot_stops_before_the_mission(tmp_path):
    """mission_for raises ConfigError (exit 2) naming the profile's key when the heartbeat says
    ArduPilot and the profile was identified on PX4."""
    from types import SimpleNamespace
    from pymavlink.dialects.v20 import common as mavlink2
    from quadlink.companion.connection import mission_for
    cfg = SimpleNamespace(profile_autopilot="PX4", profile_path=str(tmp_path / "p.toml"),
                          mission=SimpleNamespace(setpoint="rates"))
    ident = SimpleNamespace(autopilot=mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, vehicle_type=mavlink2.MAV_TYPE_QUADROTOR,
                            autopilot_name="ArduPilot", type_name="QUADROTOR", sysid=1, compid=1)
    with pytest.raises(ConfigError, match=r"p\.toml: key 'provenance\.autopilot': identified on PX4, .* ArduPilot"):
        mission_for(cfg, ident, "test", lambda *a: None)


def test_fly_profile_flags_override_one_value(tmp_path):
    from quadlink.cli.fly import add_parser, build_config
    import argparse
    path = tmp_path / "p.toml"
    P.write_profile(_profile(), path)
    sub = argparse.ArgumentParser().add_subparsers()
    add_parser(sub)
    parser = sub.choices["fly"]
    cfg = build_config(parser.parse_args(["--profile", str(path), "--log", str(tmp_path / "l")]))
    assert cfg.compensation.hover_thrust == 0.25 and cfg.predict.extra_s == 0.03 and cfg.predict.rate_tau_s == 0.04
    assert cfg.profile_autopilot == "PX4" and cfg.compensation.rate_limit_rad_s == 3.8 and not cfg.model.rotor_limits
    assert math.isclose(cfg.model.kfx_n_s_m, 0.1 * cfg.model.mass_kg)
    cfg = build_config(parser.parse_args(["--profile", str(path), "--rate-loop-delay", "0.01", "--log", str(tmp_path / "l")]))
    assert cfg.predict.extra_s == 0.01 and cfg.predict.rate_tau_s == 0.04


def test_identify_cli_bad_input_exits_2_before_connecting(tmp_path, capsys):
    from quadlink.cli.main import main
    assert main(["identify", "--out", str(tmp_path / "p.txt")]) == 2
    assert "a profile is a .toml file" in capsys.readouterr().err
    assert main(["identify", "--out", str(tmp_path / "p.toml"), "--connect", "bogus:1"]) == 2
    assert main(["identify", "--out", str(tmp_path / "p.toml"), "--controller", "nope",
                 "--log", str(tmp_path / "l")]) == 2
    assert "nope" in capsys.readouterr().err
    assert not (tmp_path / "p.toml").exists() and not (tmp_path / "l").exists()


def test_the_shipped_profile_loads_by_name():
    """configs/profiles/bundled-px4.toml, written by `quadlink identify` against the bundled
    ideal vehicle (PX4): its hover thrust and roll lag are that vehicle's (m g / F_max = 0.2496;
    the roll loop's own (J + D S) / (P S) = 41.5 ms)."""
    p = P.load_profile("bundled-px4")
    assert p.provenance.autopilot == "PX4" and p.provenance.bundled
    assert abs(p.hover.thrust - 0.2496) < 0.002 and abs(p.roll.tau_s - 0.0415) < 0.003 and p.roll.delay_s <= 0.002
    with pytest.raises(ConfigError, match="unknown profile 'bundled-px5'"):
        P.load_profile("bundled-px5")


def test_the_shipped_arducopter_profile_is_identify_s_and_flies_its_findings():
    """configs/profiles/arducopter-sitl.toml, written by `quadlink identify` against ArduCopter
    4.7 SITL (docs/autopilots.md): its hover thrust is the one measured by hand (0.365, the
    parameter says 0.39), its drag ~230x the paper vehicle's (0.0011 1/s), and it chooses the
    velocity blend that round two found by hand (a steady 24 mm/s disagreement)."""
    p = P.load_profile("arducopter-sitl")
    assert p.provenance.autopilot == "ArduPilot" and not p.provenance.bundled
    assert p.provenance.version.startswith("4.7")
    assert abs(p.hover.thrust - 0.365) < 0.005 and p.loop.hover_thrust == pytest.approx(p.hover.thrust, abs=1e-4)
    assert 0.2 < p.drag.x_per_s < 0.35 and 0.2 < p.drag.y_per_s < 0.35
    assert p.loop.velocity_from_position_s == 1.0 and not p.loop.rotor_limits
    assert p.roll.limit_source.startswith("ATC_RATE_R_MAX") and p.roll.r2 >= 0.9 and p.yaw.r2 >= 0.9


def test_the_shipped_px4_sih_profile_loads_and_is_sihs():
    """configs/profiles/px4-sih.toml, written by `quadlink identify` against PX4 SIH (main of
    March 2026, 1.18 dev, airframe 10040): identified on PX4, not the bundled vehicle; its hover
    thrust within 3 % of SIH's MPC_THR_HOVER 0.5, its roll and pitch rate loops a 35-45 ms dead
    time and a 55-75 ms lag (what it measured), the options it chose for SIH's estimate (the
    velocity blend, the integral loop) and the allocation (no rotor limits)."""
    p = P.load_profile("px4-sih")
    assert p.provenance.autopilot == "PX4" and not p.provenance.bundled
    assert p.provenance.version.startswith("1.18")
    assert abs(p.hover.thrust - 0.5) < 0.015
    for a in (p.roll, p.pitch):
        assert 0.035 <= a.delay_s <= 0.045 and 0.055 <= a.tau_s <= 0.075, a
    assert p.loop.velocity_from_position_s == 1.0 and p.loop.track_integral_per_s == 0.5
    assert not p.loop.rotor_limits


def test_guard_fences_the_start_and_refuses_an_estimate_jump():
    from quadlink.companion.excite import Guard, IdentPlan
    g = Guard(2.5)
    assert g((0.0, 0.0, 2.0), 0.0) is None and g((1.0, 1.0, 2.0), 0.5) is None
    assert "geofence" in g((2.0, 1.6, 2.0), 1.0) and g.max_distance_m > 2.5
    j = Guard(2.5)
    assert j((0.0, 0.0, 2.0), 0.0) is None
    assert "jumped 0.40 m" in j((0.4, 0.0, 2.0), 0.01)  # 0.4 m in 10 ms: 0.3 m + 5 m/s x 0.01 s allowed
    # the plan stays inside the fence, and every pulse pair is zero-mean
    plan = IdentPlan()
    from quadlink.companion.identify import FENCE_M, TRACK_FENCE_M
    assert plan.max_offset_m() + TRACK_FENCE_M < FENCE_M and FENCE_M < 3.0 and plan.duration_s < 90.0
    for what, seq in plan.pulses.items():
        assert seq and abs(sum((b - a) * v for a, b, v in seq)) < 1e-9, what
