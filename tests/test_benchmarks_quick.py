"""`python -m benchmarks --quick --json`: it completes and every row carries finite numbers.
No timing assertions: a slow or busy machine must never fail this. The suite runs the fast
sections (one offline, one over UDP); `.ci/run` runs the whole `--quick` after the suite."""
import json
import math
import subprocess
import sys

import pytest

pytestmark = pytest.mark.soak  # the whole --quick run; CI also runs it as its own step


def test_quick_benchmarks_complete_with_finite_figures(tmp_path):
    out = tmp_path / "bench.json"
    r = subprocess.run([sys.executable, "-m", "benchmarks", "--quick", "--json", str(out),
                        "--only", "controller_rows", "rk4_rows", "simulate_rows", "latency_rows"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    data = json.loads(out.read_text())
    assert data["machine"]["quick"] is True and data["machine"]["python"]
    rows = data["rows"]
    figures = [row["figure"] for row in rows]
    assert len(figures) == len(set(figures)), "figure names are unique"
    expected = {"controller update: bsc", "controller update: absmc", "controller update: absmc-ext",
                "controller update: pid", "physics RK4 step (fast stepper)"}
    assert expected <= set(figures)
    assert any(f.startswith("offline simulate") for f in figures)
    assert any(f.startswith("setpoint latency") for f in figures)
    for row in rows:
        for key in ("median", "spread"):
            assert isinstance(row[key], (int, float)) and math.isfinite(row[key]), (row["figure"], key)
        for key in ("reference_median", "ratio"):
            v = row[key]
            assert v is None or (isinstance(v, (int, float)) and math.isfinite(v)), (row["figure"], key)
        assert row["figure"] in r.stdout, "every row is in the printed table"
