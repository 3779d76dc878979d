"""Trajectories (analytic derivatives), scenarios and config validation."""
import math

import pytest

from quadlink.base.config import ConfigError
from quadlink.offline.scenarios import load_scenario, load_vehicle, scenario_names
from quadlink.base.trajectories import TRAJECTORIES, anchored, make_trajectory


def _num_diff(f, t, h=1e-5):
    a, b = f(t - h), f(t + h)
    return tuple((bi - ai) / (2 * h) for ai, bi in zip(a, b))


@pytest.mark.parametrize("name", sorted(TRAJECTORIES))
@pytest.mark.parametrize("t", [0.7, 3.3, 7.9, 12.1])
def test_derivatives_are_consistent(name, t):
    traj = make_trajectory(name)
    r = traj.sample(t)
    assert _num_diff(lambda s: traj.sample(s).pos_w_m, t) == pytest.approx(r.vel_w_m_s, abs=1e-6)
    assert _num_diff(lambda s: traj.sample(s).vel_w_m_s, t) == pytest.approx(r.acc_w_m_s2, abs=1e-5)
    assert _num_diff(lambda s: traj.sample(s).acc_w_m_s2, t) == pytest.approx(r.jerk_w_m_s3, abs=1e-4)


def test_helix_is_the_papers_reference():
    r = make_trajectory("helix").sample(2.0)
    assert r.pos_w_m == pytest.approx((math.cos(1.0), math.sin(1.0), 1.2))
    assert r.yaw_rad == 0.0


def test_anchored_starts_at_the_vehicle_and_rotates_with_heading():
    base = make_trajectory("helix")
    a = anchored(base, (3.0, -2.0, 5.0), math.pi / 2)
    r0 = a.sample(0.0)
    assert r0.pos_w_m == pytest.approx((3.0, -2.0, 5.0))
    assert r0.yaw_rad == pytest.approx(math.pi / 2)
    # the helix starts moving along +y; rotated by 90 deg it moves along -x
    assert r0.vel_w_m_s[0] == pytest.approx(-0.5) and abs(r0.vel_w_m_s[1]) < 1e-12
    # shape is preserved: distance between samples equals the base's
    b1, b2 = base.sample(1.0).pos_w_m, base.sample(4.0).pos_w_m
    a1, a2 = a.sample(1.0).pos_w_m, a.sample(4.0).pos_w_m
    assert math.dist(a1, a2) == pytest.approx(math.dist(b1, b2))


def test_unknown_trajectory_and_key_are_named():
    with pytest.raises(ConfigError, match="unknown trajectory 'helx'.*did you mean 'helix'"):
        make_trajectory("helx")
    with pytest.raises(ConfigError, match="radius.*did you mean 'radius_m'"):
        make_trajectory({"kind": "helix", "radius": 2.0})


def test_all_scenarios_load_and_the_papers_start_from_the_helix():
    names = scenario_names()
    paper = {"nominal", "disturbed", "unknown_drag", "disturbed_unknown_drag", "sensor_noise"}
    assert paper <= set(names)
    for n in names:
        s = load_scenario(n)
        assert s.model.kfx_n_s_m == pytest.approx(5.567e-4)  # controllers told the defaults
        if n not in paper:  # wind, attitude_excite: beside the paper's
            continue
        assert s.timing.duration_s == 30.0 and s.timing.steady_from_s == 10.0
        assert s.trajectory.sample(0.0).pos_w_m == pytest.approx((1.0, 0.0, 1.0))
        assert s.model.kfx_n_s_m == pytest.approx(5.567e-4)  # controllers told the defaults


def test_scenario_truths():
    assert load_scenario("unknown_drag").true_vehicle.kfx_n_s_m == 0.25
    assert load_scenario("unknown_drag").true_vehicle.kaz_nm_s2 == 5e-3
    d = load_scenario("disturbed").disturbance()
    t = 1.7
    assert d(t) == pytest.approx((0.5 + 0.3 * math.sin(0.7 * t), -0.4 + 0.3 * math.cos(0.5 * t),
                                  0.3 * math.sin(0.9 * t), 0.5 * math.sin(1.3 * t),
                                  0.5 * math.cos(1.1 * t), 0.2 * math.sin(0.8 * t)))
    n = load_scenario("sensor_noise")
    assert n.timing.control_rate_hz == 100.0 and n.timing.control_delay_s == 0.01
    assert n.noise.pos_m == 0.005 and n.noise.angle_rad == pytest.approx(math.radians(0.2))


def test_unknown_scenario_lists_valid_names():
    with pytest.raises(ConfigError, match="unknown scenario 'nominl'.*did you mean 'nominal'.*valid:"):
        load_scenario("nominl")


def test_config_typo_names_file_line_and_key(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text('[scenario]\nname = "x"\n\n[true_vehicle]\nmass_kg = 0.5\nkfx_n_sm = 0.1\n')
    with pytest.raises(ConfigError) as e:
        load_scenario(f)
    msg = str(e.value)
    assert f"{f}:6" in msg and "true_vehicle.kfx_n_sm" in msg and "did you mean 'kfx_n_s_m'" in msg


def test_config_wrong_type_and_nan_are_rejected(tmp_path):
    f = tmp_path / "v.toml"
    f.write_text('[vehicle]\nmass_kg = "heavy"\n')
    with pytest.raises(ConfigError, match=r"v.toml:2: key 'vehicle.mass_kg': expected a number"):
        load_vehicle(f)
    f.write_text('[vehicle]\nmass_kg = nan\n')
    with pytest.raises(ConfigError, match="must be finite"):
        load_vehicle(f)
    f.write_text('[vehicle]\nmass_kg = -0.4\n')
    with pytest.raises(ConfigError, match="positive"):
        load_vehicle(f)
    f.write_text('[vehicle\nmass_kg = 1\n')
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_vehicle(f)
