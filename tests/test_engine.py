"""The compiled offline engine flies what the Python engine flies, to 1e-9 (in practice bit for
bit): every scenario against the recorded metrics of the Python engine, and every trajectory
kind, disturbance kind, noise, delay, override, crash and hold against the Python loop."""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

import controllers
from controllers.types import Reference
from quadlink.base.trajectories import (Circle, FigureEight, Helix, Hover, SmoothStep, anchored,
                                        make_trajectory)
from quadlink.offline import noise_kernel
from quadlink.offline.engine import noise_setup
from quadlink.offline.results import LOG_FIELDS
from quadlink.offline.scenarios import load_scenario
from quadlink.offline.simulate import simulate
from sim_bridge.noise import MeasurementNoise, NoiseSpec

FIXTURE = Path(__file__).parent / "fixtures" / "compare_all_python_engine.json"
REL = 1e-9


def _close(a, b, where):
    if isinstance(a, float) and isinstance(b, float):
        assert a == pytest.approx(b, rel=REL, abs=1e-300) or (math.isnan(a) and math.isnan(b)), where
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _close(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _close(x, y, f"{where}[{i}]")
    else:
        assert a == b, where


def _same_flight(got, want):
    for k in want.metrics:
        if k != "wall_s":
            _close(got.metrics[k], want.metrics[k], k)
    assert set(got.log) == set(LOG_FIELDS)
    for k in LOG_FIELDS:
        a, b = got.log[k], want.log[k]
        assert a.shape == b.shape, k
        np.testing.assert_allclose(a, b, rtol=REL, atol=1e-300, equal_nan=True, err_msg=k)


def test_every_scenario_and_controller_matches_the_recorded_python_engine():
    """The 20 flights of `quadlink compare --scenario all`, recorded before the compiled
    engine existed."""
    recorded = json.loads(FIXTURE.read_text())["results"]
    assert len(recorded) == 20
    scenarios = {}
    for want in recorded:
        scn = scenarios.setdefault(want["scenario"], load_scenario(want["scenario"]))
        got = simulate(want["controller"], scn).metrics
        assert got["wall_s"] > 0.0
        for k, v in want.items():
            _close(got[k], v, f"{want['controller']}/{want['scenario']}: {k}")


def _scenario(name="disturbed", **changes):
    scn = load_scenario(name)
    timing = changes.pop("timing", {})
    if timing:
        changes["timing"] = dataclasses.replace(scn.timing, **timing)
    return dataclasses.replace(scn, **changes)


def _both(name, scn, **kw):
    got = simulate(name, scn, engine="compiled", **kw)
    want = simulate(name, scn, engine="python", **kw)
    _same_flight(got, want)
    return got


@pytest.mark.parametrize("name", controllers.NAMES)
def test_noise_and_delay_fly_alike(name):
    got = _both(name, load_scenario("sensor_noise"), duration_s=4.0)
    assert len(got.log["t"]) == 400


@pytest.mark.parametrize("traj", [
    Hover((0.5, -0.2, 1.5), 0.3), Circle(0.8, 0.7, 1.2, -0.4), Helix(1.2, 0.4, 0.5, 0.2, 0.1),
    FigureEight(1.0, 0.6, 1.0, 0.2),
    SmoothStep(((0.0, 0.0, 1.0), (1.0, 0.5, 1.0), (0.0, 1.0, 1.5)), 1.0, 0.5, 0.2),
    anchored(Helix(), (0.3, -0.4, 0.0), 0.7), anchored(FigureEight(), (1.0, 1.0, 0.5), -2.0)],
    ids=lambda t: type(t).__name__ if type(t).__name__ != "Anchored" else f"Anchored-{type(t.base).__name__}")
def test_every_trajectory_kind_flies_alike(traj):
    _both("absmc-ext", _scenario(trajectory=traj), duration_s=4.0)


class _Wobble:
    """A trajectory the compiled engine does not know (sampled beforehand in Python)."""

    def sample(self, t):
        return Reference((0.3 * math.sin(t), 0.0, 1.0 + 0.1 * t), (0.3 * math.cos(t), 0.0, 0.1))


def test_an_unknown_trajectory_is_sampled_beforehand_and_flies_alike():
    _both("pid", _scenario(trajectory=_Wobble()), duration_s=3.0)


class _GoesNaN:
    """A reference that turns non-finite after 1 s: the law holds its last safe command."""

    def sample(self, t):
        return Reference((0.0, 0.0, 1.0 if t < 1.0 else math.nan))


@pytest.mark.parametrize("name", controllers.NAMES)
def test_a_non_finite_reference_holds_the_last_command_alike(name):
    got = _both(name, _scenario("nominal", trajectory=_GoesNaN()), duration_s=2.0)
    m = got.log["thrust_n"]
    assert np.all(m[1000:] == m[999])  # held: the command of the last finite tick


@pytest.mark.parametrize("table", [
    {"kind": "constant", "value": {"x": 0.3, "psi": -0.1}},
    {"kind": "step_gust", "value": {"y": 2.0, "phi": 1.0}, "t_start_s": 1.0, "t_end_s": 2.0},
    {"kind": "random", "rms": {"x": 0.5, "theta": 0.3}, "bandwidth_hz": 2.0, "seed": 3},
    [{"kind": "sines", "offset": {"z": 0.1}, "terms": {"x": [[0.3, 0.7, 0.2]]}},
     [{"kind": "constant", "value": [0.1, 0.0, 0.0, 0.0, 0.2, 0.0]}, {"kind": "none"}]],
], ids=["constant", "step_gust", "random", "nested-sum"])
def test_every_disturbance_kind_flies_alike(table):
    _both("bsc", _scenario(disturbance_table=table), duration_s=3.0)


def test_overrides_x0_rate_and_disturbance_clock_fly_alike():
    x0 = (0.2, -0.1, 1.1, 0.1, 0.0, -0.2, 0.05, -0.03, 0.4, 0.1, 0.0, 0.0)
    _both("absmc", load_scenario("disturbed"), duration_s=3.0, x0=x0, control_rate_hz=250.0,
          disturbance_t0_s=12.5, trajectory=anchored(Helix(), x0[:3], x0[8]))


def test_a_crash_ends_both_flights_alike_with_the_same_words():
    x0 = (0.0, 0.0, 0.02, 0.0, 0.0, -4.0) + (0.0,) * 6  # falling at 4 m/s, 2 cm up
    got = _both("bsc", load_scenario("nominal"), duration_s=3.0, x0=x0)
    assert got.metrics["crash"].startswith("touchdown at ")
    assert got.metrics["diverged"] is True
    flip = (0.0, 0.0, 5.0, 0.0, 0.0, 0.0, 1.3, 0.0, 0.0, 30.0, 0.0, 0.0)
    got = _both("pid", load_scenario("nominal"), duration_s=3.0, x0=flip)
    assert got.metrics["crash"].startswith("flipped")


def test_the_print_drag_form_flies_alike():
    scn = load_scenario("unknown_drag")
    scn = dataclasses.replace(scn, true_vehicle=dataclasses.replace(scn.true_vehicle, angular_drag="print"))
    _both("absmc-ext", scn, duration_s=3.0)


def test_a_given_controller_is_flown_in_place_like_update_would():
    scn = load_scenario("disturbed_unknown_drag")
    a = controllers.make_controller("absmc-ext", scn.model)
    b = controllers.make_controller("absmc-ext", scn.model)
    simulate("absmc-ext", scn, duration_s=2.0, controller=a, engine="compiled")
    simulate("absmc-ext", scn, duration_s=2.0, controller=b, engine="python")
    assert a.status == b.status and a.status.updates == 2000
    # and it goes on from there: the last safe command is known to the Python face too
    s = controllers.types.State((math.nan, 0.0, 0.0), (0.0,) * 3, (0.0,) * 3, (0.0,) * 3)
    r = Reference((0.0, 0.0, 1.0))
    assert a.update(s, r, 1e-3) == b.update(s, r, 1e-3)


def test_progress_is_reported_about_once_a_simulated_second():
    seen = []
    res = simulate("bsc", load_scenario("nominal"), duration_s=5.0, progress=seen.append)
    assert len(seen) == 5 and seen == sorted(seen) and seen[-1] == res.log["t"][-1]


def test_compiled_noise_is_measurement_noises_draws():
    spec = NoiseSpec(0.005, 0.02, 0.003, 0.0, seed=7)  # rates unnoised: 9 draws a tick
    noise = MeasurementNoise(spec)
    sig, st = noise_setup(spec)
    z = [noise_kernel.gauss(st) for _ in range(9 * 50)]
    x = (0.0,) * 12
    k = 0
    for _ in range(50):
        y = noise.apply(x)
        for i in range(12):
            want = y[i]
            got = 0.0 + (0.0 + z[k] * sig[i]) if sig[i] else 0.0
            k += bool(sig[i])
            assert got == want
    assert k == 450


def test_fly_is_the_engine_simulate_uses_and_unpacks_to_metrics_and_log():
    from quadlink.offline.engine import fly
    scn = load_scenario("disturbed")
    metrics, log = fly("absmc", scn, duration_s=1.0)
    want = simulate("absmc", scn, duration_s=1.0)
    assert {k: v for k, v in metrics.items() if k != "wall_s"} == \
        {k: v for k, v in want.metrics.items() if k != "wall_s"}
    assert all(np.array_equal(log[k], want.log[k], equal_nan=True) for k in LOG_FIELDS)


def test_unknown_engine_is_refused_with_the_valid_names():
    with pytest.raises(ValueError, match="compiled, python"):
        simulate("bsc", load_scenario("nominal"), engine="fast")


CONFIG_TRAJECTORIES = ["hover", "step", "circle", "helix", "figure8",
                       {"kind": "figure8", "yaw_amp_rad": 0.6, "yaw_omega_rad_s": 0.9},
                       {"kind": "step", "waypoints_w_m": [[0, 0, 1], [1.5, -0.5, 2], [0.2, 0.3, 1.2]],
                        "segment_s": 2.5, "dwell_s": 0.7, "yaw_rad": 0.4}]


@pytest.mark.parametrize("table", CONFIG_TRAJECTORIES, ids=lambda t: t if isinstance(t, str) else t["kind"] + "+")
@pytest.mark.parametrize("anchor", [None, ((0.3, -0.4, 0.2), 0.7)], ids=["plain", "anchored"])
def test_a_trajectory_from_config_compiles(table, anchor):
    """What the compiled engine samples is what trajectory.sample(t) gives, to 1e-12, at 2001
    instants over 40 s (segments, dwells and the end of a step included)."""
    from quadlink.offline.refs import compile_trajectory, reference, sample_table
    traj = make_trajectory(table)
    if anchor is not None:
        traj = anchored(traj, *anchor)
    tr = compile_trajectory(traj)
    assert tr is not None
    times = np.linspace(0.0, 40.0, 2001)
    want = sample_table(traj, times)
    got = np.zeros_like(want)
    inp = np.zeros(24)
    for i, t in enumerate(times):
        reference(tr, np.zeros((1, 12)), 0, float(t), inp)
        got[i] = inp[12:24]
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    assert np.ptp(want[:, :3], axis=0).max() > 0.1 or table == "hover"   # the reference moves


def test_an_unknown_trajectory_does_not_compile():
    from quadlink.offline.refs import compile_trajectory
    assert compile_trajectory(_Wobble()) is None


@pytest.mark.soak  # compiles every law from an empty cache: ~25 s
def test_a_first_run_says_it_compiles_and_a_cached_run_says_nothing(tmp_path):
    """Real processes with their own empty numba cache: the first compiles (one line on
    stderr, with the time it took), the second loads the cached machine code silently."""
    import os
    import subprocess
    import sys
    code = ("from quadlink.offline.scenarios import load_scenario\n"
            "from quadlink.offline.simulate import simulate\n"
            "print(simulate('pid', load_scenario('nominal'), duration_s=0.2).metrics['rms_error_m'])\n")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    runs = [subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                           timeout=900) for _ in range(2)]
    for r in runs:
        assert r.returncode == 0, r.stderr[-2000:]
    first, second = (r.stderr.strip().splitlines() for r in runs)
    compiling = [line for line in first if "first run only, cached for the next runs" in line]
    assert compiling and all(line.endswith(" s") for line in compiling), first
    assert not any("compil" in line for line in second), second
    assert runs[0].stdout == runs[1].stdout  # and the cached code flies the same flight


def test_flights_sharing_their_clock_inputs_fly_as_alone():
    """engine.SharedClock (quadlink compare: a scenario's disturbance, wind, reference and noise
    computed once for every law) changes no float; a flight whose clock differs computes its own."""
    from quadlink.offline.engine import SharedClock
    noisy = load_scenario("sensor_noise").noise
    scn = dataclasses.replace(load_scenario("wind"), noise=noisy,
                              disturbance_table=load_scenario("disturbed").disturbance_table,
                              trajectory=anchored(FigureEight(), (1.0, 1.0, 0.5), -2.0))
    shared = SharedClock()
    for name in controllers.NAMES:
        for kw in ({}, {"disturbance_t0_s": 1.5}):  # the second: not the clock that was shared
            got = simulate(name, scn, duration_s=2.0, shared=shared, **kw)
            want = simulate(name, scn, duration_s=2.0, **kw)
            assert got.metrics == {**want.metrics, "wall_s": got.metrics["wall_s"]}, name
            for k in LOG_FIELDS:
                np.testing.assert_array_equal(got.log[k], want.log[k], err_msg=f"{name} {kw}: {k}")
    assert shared.flights == len(controllers.NAMES) and shared._tables[0].shape[0] == 4001
