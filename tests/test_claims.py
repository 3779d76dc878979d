"""The paper's claims C1-C4 (docs/paper.md) and the quality goals, on the named scenarios, through
the same path as `quadlink simulate` / `quadlink compare`.

Each claim is checked as the paper states it, and each law on each scenario is also held to
MARGIN (1.1x) the steady RMS it achieves (STEADY_RMS_MM), so that a change that makes one law
10 % worse on one scenario fails even where the claim (a ratio, or 5 mm) would still hold. The
offline flights are deterministic (the noise is seeded): the figures repeat to the last digit,
so the margin is for other machines and compilers, not for noise. A 20 % change of one gain
moves the worst scenario's figure by 0-40 % (most position-layer gains by 10-30 %)."""
import functools
import math

import pytest

from quadlink.offline.scenarios import load_scenario
from quadlink.offline.simulate import simulate

PAPER = ("bsc", "absmc", "absmc-ext")
LAWS = PAPER + ("absmc-bias", "pid")
MARGIN = 1.1

# steady RMS [mm] measured with `quadlink compare --scenario all` (and wind, attitude_excite)
STEADY_RMS_MM = {
    "nominal":                {"bsc": 0.551, "absmc": 0.333, "absmc-ext": 0.303, "absmc-bias": 0.250, "pid": 0.560},
    "disturbed":              {"bsc": 71.86, "absmc": 26.37, "absmc-ext": 26.16, "absmc-bias": 5.723, "pid": 41.99},
    "unknown_drag":           {"bsc": 24.97, "absmc": 11.50, "absmc-ext": 0.362, "absmc-bias": 0.651, "pid": 29.30},
    "disturbed_unknown_drag": {"bsc": 72.88, "absmc": 26.06, "absmc-ext": 23.66, "absmc-bias": 5.844, "pid": 34.38},
    "sensor_noise":           {"bsc": 71.89, "absmc": 25.35, "absmc-ext": 24.16, "absmc-bias": 7.963, "pid": 33.79},
    "wind":                   {"bsc": 135.4, "absmc": 39.69, "absmc-ext": 37.46, "absmc-bias": 2.630, "pid": 28.67},
    "attitude_excite":        {"bsc": 52.46, "absmc": 13.58, "absmc-ext": 1.683, "absmc-bias": 1.711, "pid": 86.54},
}


@functools.lru_cache(maxsize=None)
def run(controller, scenario, switch=None):
    return simulate(controller, load_scenario(scenario), switch=switch).metrics


@pytest.mark.parametrize("ctrl", PAPER)
def test_c1_nominal_tracking_within_5_mm(ctrl):
    """The claim (<= 5 mm), and each law within MARGIN of its own figure: bsc 0.55, absmc 0.33,
    absmc-ext 0.30 mm."""
    m = run(ctrl, "nominal")
    assert not m["diverged"]
    assert m["steady_rms_error_m"] <= 0.005, m
    assert m["steady_rms_error_m"] <= 1e-3 * MARGIN * STEADY_RMS_MM["nominal"][ctrl], m


@pytest.mark.parametrize("scenario", sorted(STEADY_RMS_MM))
@pytest.mark.parametrize("ctrl", LAWS)
def test_every_law_tracks_every_scenario_within_10_percent_of_its_measured_figure(ctrl, scenario):
    m = run(ctrl, scenario)
    assert not m["diverged"]
    assert m["steady_rms_error_m"] <= 1e-3 * MARGIN * STEADY_RMS_MM[scenario][ctrl], \
        (m["steady_rms_error_m"], STEADY_RMS_MM[scenario][ctrl])


def test_every_bundled_scenario_has_its_tracking_figures():
    from quadlink.offline.scenarios import scenario_names
    assert set(STEADY_RMS_MM) == set(scenario_names())


def test_c2_absmc_at_most_half_of_bsc_under_disturbance():
    bsc, absmc = run("bsc", "disturbed"), run("absmc", "disturbed")
    assert absmc["steady_rms_error_m"] <= 0.5 * bsc["steady_rms_error_m"], (bsc, absmc)


def test_c3_extended_at_most_half_of_absmc_with_unknown_drag_and_rho_converges():
    absmc, ext = run("absmc", "unknown_drag"), run("absmc-ext", "unknown_drag")
    assert ext["steady_rms_error_m"] <= 0.5 * absmc["steady_rms_error_m"], (absmc, ext)
    truth = ext["true_drag_over_inertia"]["position"]
    rho = ext["estimates"]["rho"][:3]
    for est, true in zip(rho, truth):  # measured 0.499, 0.506, 0.512 against 0.514 (within 3 %)
        assert abs(est - true) <= 0.06 * true, (rho, truth)


@pytest.mark.parametrize("ctrl", ["absmc", "absmc-ext"])
def test_c4_sign_chatters_ten_times_more_than_tanh_at_similar_tracking(ctrl):
    """Measured: chattering 472 against 0.0037 (absmc) and 0.0046 N m/s (absmc-ext); steady
    RMS sign / tanh 1.0057 (26.52 / 26.37 mm) and 1.0076 (26.36 / 26.16 mm)."""
    tanh, sign = run(ctrl, "disturbed", "tanh"), run(ctrl, "disturbed", "sign")
    assert sign["chattering"] >= 10.0 * tanh["chattering"], (tanh["chattering"], sign["chattering"])
    # "similar tracking": both stay on the track, within 3 % of each other
    assert not sign["diverged"] and not tanh["diverged"]
    ratio = sign["steady_rms_error_m"] / tanh["steady_rms_error_m"]
    assert 0.97 <= ratio <= 1.03, ratio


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
