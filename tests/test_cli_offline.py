"""`quadlink simulate` and `quadlink compare` as a user runs them (real subprocesses)."""
import csv
import json
import subprocess
import sys

import pytest

import controllers


def ql(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "quadlink", *args], capture_output=True,
                          text=True, timeout=timeout)


def test_simulate_json_plot_and_log(tmp_path):
    png, log = tmp_path / "run.png", tmp_path / "run.csv"
    r = ql("simulate", "--controller", "absmc-ext", "--scenario", "nominal", "--duration", "12",
           "--json", "--plot", str(png), "--log", str(log))
    assert r.returncode == 0, r.stderr
    m = json.loads(r.stdout)
    assert m["controller"] == "absmc-ext" and m["scenario"] == "nominal"
    assert m["duration_s"] == pytest.approx(12.0)
    # the command flies what the library flies (0.265 mm here), to the last digit
    from quadlink.offline.scenarios import load_scenario
    from quadlink.offline.simulate import simulate
    want = simulate("absmc-ext", load_scenario("nominal"), duration_s=12.0).metrics
    for key in ("steady_rms_error_m", "steady_max_error_m", "rms_error_m", "chattering"):
        assert m[key] == pytest.approx(want[key], rel=1e-12), key
    assert png.stat().st_size > 10_000
    assert (tmp_path / "run_figures" / "estimates.png").exists()
    rows = list(csv.DictReader(log.open()))
    assert len(rows) == 12_000 and float(rows[-1]["t"]) == pytest.approx(11.999)


def test_simulate_table_and_sign_switch():
    r = ql("simulate", "--controller", "absmc", "--scenario", "disturbed", "--switch", "sign",
           "--duration", "11")
    assert r.returncode == 0, r.stderr
    assert "absmc" in r.stdout and "sign" in r.stdout and "steady RMS" in r.stdout


@pytest.mark.parametrize("args,words", [
    (("--controller", "bsk"), ["unknown controller 'bsk'", "bsc", "absmc-ext", "pid"]),
    (("--scenario", "windy"), ["unknown scenario 'windy'", "nominal", "sensor_noise"]),
    (("--controller", "bsc", "--switch", "sign"), ["no sliding-mode switch"]),
    (("--duration", "-3"), ["--duration must be a positive"]),
])
def test_bad_input_exits_non_zero_and_lists_valid_choices(args, words):
    r = ql("simulate", *args)
    assert r.returncode == 2
    for w in words:
        assert w in r.stderr, r.stderr


def test_compare_json_and_figures(tmp_path):
    r = ql("compare", "--scenario", "nominal", "--json", "--plot-dir", str(tmp_path))
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)["results"]
    assert [m["controller"] for m in res] == list(controllers.NAMES)
    for name in ("path_3d", "error", "commands", "estimates"):
        assert (tmp_path / "nominal" / f"{name}.png").stat().st_size > 10_000
    n = len(controllers.NAMES)
    assert f"[{n}/{n}]" in r.stderr  # progress


def test_compare_unknown_scenario():
    r = ql("compare", "--scenario", "nope")
    assert r.returncode == 2 and "unknown scenario" in r.stderr
