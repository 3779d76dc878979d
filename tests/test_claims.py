"""The paper's claims C1-C4 (docs/paper.md) and the quality goals, on the named scenarios, through
the same path as `quadlink simulate` / `quadlink compare`."""
import functools
import math

import pytest

from quadlink.offline.scenarios import load_scenario
from quadlink.offline.simulate import simulate

PAPER = ("bsc", "absmc", "absmc-ext")


@functools.lru_cache(maxsize=None)
def run(controller, scenario, switch=None):
    return simulate(controller, load_scenario(scenario), switch=switch).metrics


@pytest.mark.parametrize("ctrl", PAPER)
def test_c1_nominal_tracking_within_5_mm(ctrl):
    m = run(ctrl, "nominal")
    assert not m["diverged"]
    assert m["steady_rms_error_m"] <= 0.005, m


def test_c2_absmc_at_most_half_of_bsc_under_disturbance():
    bsc, absmc = run("bsc", "disturbed"), run("absmc", "disturbed")
    assert absmc["steady_rms_error_m"] <= 0.5 * bsc["steady_rms_error_m"], (bsc, absmc)


def test_c3_extended_at_most_half_of_absmc_with_unknown_drag_and_rho_converges():
    absmc, ext = run("absmc", "unknown_drag"), run("absmc-ext", "unknown_drag")
    assert ext["steady_rms_error_m"] <= 0.5 * absmc["steady_rms_error_m"], (absmc, ext)
    truth = ext["true_drag_over_inertia"]["position"]
    rho = ext["estimates"]["rho"][:3]
    for est, true in zip(rho, truth):
        assert abs(est - true) <= 0.25 * true, (rho, truth)


@pytest.mark.parametrize("ctrl", ["absmc", "absmc-ext"])
def test_c4_sign_chatters_ten_times_more_than_tanh_at_similar_tracking(ctrl):
    tanh, sign = run(ctrl, "disturbed", "tanh"), run(ctrl, "disturbed", "sign")
    assert sign["chattering"] >= 10.0 * tanh["chattering"], (tanh["chattering"], sign["chattering"])
    # "similar tracking": both stay on the track, within a factor 3 of each other
    assert not sign["diverged"] and not tanh["diverged"]
    ratio = sign["steady_rms_error_m"] / tanh["steady_rms_error_m"]
    assert 1 / 3 <= ratio <= 3, ratio


def test_extended_absmc_within_3_cm_on_disturbed_unknown_drag():
    m = run("absmc-ext", "disturbed_unknown_drag")
    assert m["steady_rms_error_m"] <= 0.03, m


@pytest.mark.parametrize("ctrl", PAPER + ("pid",))
def test_no_controller_diverges_on_sensor_noise(ctrl):
    m = run(ctrl, "sensor_noise")
    assert not m["diverged"], m
    assert math.isfinite(m["steady_rms_error_m"])


def test_json_record_has_the_documented_fields():
    m = run("absmc-ext", "nominal")
    for key in ("controller", "scenario", "switch", "duration_s", "rms_error_m",
                "steady_rms_error_m", "steady_max_error_m", "chattering", "effort",
                "diverged", "estimates", "true_drag_over_inertia", "wall_s"):
        assert key in m
    assert m["duration_s"] == pytest.approx(30.0)
    assert len(m["estimates"]["rho"]) == 6 and len(m["estimates"]["c1_hat"]) == 6
    assert run("bsc", "nominal")["estimates"] == {"c1_hat": None, "rho": None}
