"""Sweep specs are validated like every other config: a bad one is exit status 2 with
file:line:key and what is valid, before any flight; the sampling depends on (seed, i) only."""
from __future__ import annotations

import re

import numpy as np
import pytest

from quadlink.base.config import ConfigError
from quadlink.offline.scenarios import load_scenario
from quadlink.sweep.sampling import draw, make_flight, sample_values
from quadlink.sweep.spec import Dist, load_spec, sweep_names

from test_sweep_support import SMALL, quadlink, write_spec


def test_the_bundled_specs_load():
    assert {"robustness", "quick"} <= set(sweep_names())
    for name in sweep_names():
        spec = load_spec(name)
        make_flight(spec, spec.scenario(), 0)
    spec = load_spec("robustness")
    assert spec.controllers == ("bsc", "absmc", "absmc-ext", "absmc-bias", "pid", "se3", "l1-se3",
                                "absmc-robust")
    assert spec.flights == 10000 and spec.seed == 2027 and len(spec.columns) >= 15
    narrow = load_spec("robustness_narrow")  # the first study, kept reproducible
    assert narrow.flights == 1000 and narrow.seed == 2026 and narrow.controllers == spec.controllers


@pytest.mark.parametrize("edit,key,message", [
    (("mass_scale = {", "mas_scale = {"), "vary.mas_scale", "unknown quantity (did you mean 'mass_scale'?)"),
    (('dist = "loguniform"', 'dist = "lognormal"'), "vary.drag_pos_scale", "unknown distribution 'lognormal'"),
    (("flights = 4", "flights = -3"), "sweep.flights", "must be in [1,"),
    (("duration_s = 3.0", "duration_s = -5.0"), "sweep.duration_s", "must be a positive number of seconds, got -5"),
    (("steady_from_s = 1.5", "steady_from_s = 4.0"), "sweep.steady_from_s", "must lie inside (0, duration_s) = (0, 3) s"),
    (("seed = 7", "seed = 7\nworkers = 2"), "sweep.workers", "unknown key"),
    (("low = 0.8, high = 1.2", "low = 1.2, high = 0.8"), "vary.mass_scale", "must not exceed high"),
    (("low = 1.0, high = 500.0", "low = 0.0, high = 500.0"), "vary.drag_pos_scale", "log-uniform distribution needs low > 0"),
    (("std = 0.5,", "std = 0.0,"), "vary.disturbance_amp_scale", "std must be > 0"),
    (("values = [200, 250]", "values = [200, 5000]"), "vary.control_rate_hz", "outside the valid range"),
    (("high = 0.005 }", "high = 0.005, mode = 1 }"), "vary.noise_pos_m", "unknown key 'mode'"),
    (("values = [200, 250]", "values = [200, 300]"), "vary.control_rate_hz",
     "300 Hz does not divide the physics rate 1000 Hz (it would fly at 333.333 Hz)"),
    (('control_rate_hz = { dist = "choice", values = [200, 250] }',
      'control_rate_hz = { dist = "uniform", low = 100, high = 1000 }'), "vary.control_rate_hz",
     'give dist = "choice" of rates that divide 1000 Hz'),
    (('controllers = ["bsc", "absmc-ext"]', 'controllers = ["bsc", "absmcext"]'), "sweep.controllers",
     "did you mean 'absmc-ext'?"),
])
def test_a_bad_spec_names_file_line_and_key(tmp_path, edit, key, message):
    text = SMALL.format(flights=4, extra="")
    assert edit[0] in text
    path = write_spec(tmp_path, text=text.replace(edit[0], edit[1], 1))
    with pytest.raises(ConfigError) as e:
        load_spec(path)
    assert re.match(rf"{re.escape(str(path))}:\d+: key '{re.escape(key)}'", str(e.value)), str(e.value)
    assert message in str(e.value)


@pytest.mark.parametrize("edit,key,message", [
    (("mass_scale = {", "mass_scalar = {"), "vary.mass_scalar", "unknown quantity (did you mean 'mass_scale'?)"),
    (('dist = "uniform", low = 0.8', 'dist = "uniformm", low = 0.8'), "vary.mass_scale",
     "unknown distribution 'uniformm' (did you mean 'uniform'?)"),
    (("flights = 4", "flights = -4"), "sweep.flights", "the number of flights must be in [1,"),
])
def test_the_cli_exits_2_with_file_line_key_before_flying(tmp_path, edit, key, message):
    text = SMALL.format(flights=4, extra="").replace(*edit, 1)
    path = write_spec(tmp_path, text=text)
    r = quadlink("sweep", path, "--out", tmp_path / "out", timeout=60)
    assert r.returncode == 2, r.stderr
    line = next(n for n, s in enumerate(text.splitlines(), 1) if edit[1] in s)
    assert f"quadlink sweep: error: {path}:{line}: key '{key}': {message}" in r.stderr
    assert not (tmp_path / "out").exists()  # nothing started


def test_a_scenario_and_a_sweep_refuse_a_control_rate_with_one_check(tmp_path):
    """One validation of the timing (quadlink.base.timing): a rate the scenario loader refuses
    is refused by a sweep in the same words, and a sweep on that scenario names its file."""
    scn = tmp_path / "rate300.toml"
    scn.write_text("[timing]\ncontrol_rate_hz = 300.0\n")
    with pytest.raises(ConfigError) as from_scenario:
        load_scenario(scn)
    text = SMALL.format(flights=4, extra="")
    with pytest.raises(ConfigError) as from_sweep:
        load_spec(write_spec(tmp_path / "a", text=text.replace("values = [200, 250]", "values = [200, 300]")))
    assert str(from_scenario.value).startswith(f"{scn}:2: key 'timing.control_rate_hz': 300 Hz does not divide")
    assert str(from_sweep.value).split("control_rate_hz': ")[1] == str(from_scenario.value).split("control_rate_hz': ")[1]
    on_it = write_spec(tmp_path / "b", text=text.replace('base_scenario = "disturbed"', f'base_scenario = "{scn}"'))
    with pytest.raises(ConfigError) as based:
        load_spec(on_it)
    assert str(based.value) == f"{on_it}:3: key 'sweep.base_scenario': {from_scenario.value}"


def test_a_steady_window_the_spec_leaves_to_its_scenario_says_so(tmp_path):
    text = SMALL.format(flights=4, extra="").replace("steady_from_s = 1.5\n", "")
    with pytest.raises(ConfigError) as e:  # disturbed's steady window starts at 10 s: after 3 s
        load_spec(write_spec(tmp_path, text=text))
    assert "key 'sweep.steady_from_s' (not set: the base scenario's steady_from_s): must lie inside" in str(e.value)


def test_bad_command_line_values_exit_2(tmp_path):
    r = quadlink("sweep", write_spec(tmp_path), "--flights", "-1", timeout=60)
    assert r.returncode == 2 and "--flights must be at least 1, got -1" in r.stderr


def test_gain_scales_only_for_numeric_gains_of_swept_controllers(tmp_path):
    bad = write_spec(tmp_path, extra='[vary.gains.absmc-ext]\nswitch = { dist = "uniform", low = 0.5, high = 2.0 }\n')
    with pytest.raises(ConfigError, match=r"vary.gains.absmc-ext.switch': not a numeric gain"):
        load_spec(bad)
    other = write_spec(tmp_path, extra='[vary.gains.pid]\npos_p_1_s = { dist = "uniform", low = 0.5, high = 2.0 }\n')
    with pytest.raises(ConfigError, match="pid is not among sweep.controllers"):
        load_spec(other)
    good = write_spec(tmp_path, extra='[vary.gains.bsc]\na0_pos_1_s = { dist = "uniform", low = 0.5, high = 2.0 }\n')
    spec = load_spec(good)
    f = make_flight(spec, spec.scenario(), 3)
    s = f.values["gains.bsc.a0_pos_1_s"]
    assert 0.5 <= s <= 2.0 and f.gains["bsc"].a0_pos_1_s == pytest.approx((3.0 * s,) * 3)
    assert "absmc-ext" not in f.gains


def test_flight_i_depends_on_seed_and_i_only(tmp_path):
    spec = load_spec(write_spec(tmp_path, flights=10))
    wider = load_spec(write_spec(tmp_path / "w", flights=10, extra="inertia_scale = { dist = \"uniform\", low = 0.9, high = 1.1 }\n"))
    assert sample_values(spec, 5) == sample_values(spec, 5)
    assert sample_values(spec, 5) != sample_values(spec, 6)
    w = sample_values(wider, 5)
    assert {k: w[k] for k in spec.columns} == sample_values(spec, 5)  # a new quantity moves no other
    f = make_flight(spec, spec.scenario(), 5)
    v = f.values
    assert f.scenario.true_vehicle.mass_kg == pytest.approx(0.486 * v["mass_scale"])
    assert f.scenario.true_vehicle.kfx_n_s_m == pytest.approx(5.567e-4 * v["drag_pos_scale"])
    assert f.scenario.timing.control_rate_hz == v["control_rate_hz"] and f.scenario.timing.control_delay_s == 0.002
    assert f.scenario.noise.pos_m == v["noise_pos_m"] and f.scenario.noise.seed == f.flight_seed
    assert f.x0[0] == v["initial_dx_m"]
    assert f.scenario.model == spec.scenario().model  # the controllers are told nothing new
    base = spec.scenario().disturbance()(1.0)
    got = f.scenario.disturbance()(1.0)
    # "disturbed": offsets x = 0.5, y = -0.4 (not scaled here) plus sines (scaled)
    offset = np.array([0.5, -0.4, 0.0, 0.0, 0.0, 0.0])
    assert v["disturbance_amp_scale"] != 1.0
    assert np.allclose(np.array(got) - offset, (np.array(base) - offset) * v["disturbance_amp_scale"])


def test_distributions_stay_inside_their_bounds():
    rng = np.random.default_rng(1)
    tn = [draw(Dist("truncnormal", low=0.0, high=1.0, mean=0.9, std=1.0), rng) for _ in range(2000)]
    assert 0.0 <= min(tn) and max(tn) <= 1.0 and 0.5 < np.mean(tn) < 0.6
    lu = np.array([draw(Dist("loguniform", low=1.0, high=100.0), rng) for _ in range(4000)])
    assert lu.min() >= 1.0 and lu.max() <= 100.0
    assert 0.45 < np.mean(lu < 10.0) < 0.55  # half the mass below the geometric middle
    ch = {draw(Dist("choice", values=(1.0, 2.0, 3.0)), rng) for _ in range(100)}
    assert ch == {1.0, 2.0, 3.0}
