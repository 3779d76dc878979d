"""`python -m benchmarks --quick --json` as CI runs it: it completes and every row carries
finite numbers. No timing assertions: a slow or busy machine must never fail this."""
import json
import math
import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow


def test_quick_benchmarks_complete_with_finite_figures(tmp_path):
    out = tmp_path / "bench.json"
    r = subprocess.run([sys.executable, "-m", "benchmarks", "--quick", "--json", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    data = json.loads(out.read_text())
    assert data["machine"]["quick"] is True and data["machine"]["python"]
    rows = data["rows"]
    figures = [row["figure"] for row in rows]
    assert len(figures) == len(set(figures)), "figure names are unique"
    from benchmarks.__main__ import sections
    expected = {"controller update: bsc", "controller update: absmc", "controller update: absmc-ext",
                "controller update: pid", "physics RK4 step (fast stepper)"}
    assert expected <= set(figures)
    assert any(f.startswith("offline simulate") for f in figures)
    assert any(f.startswith("scaling:") for f in figures)
    names = {s.__name__ for s in sections()}
    if "lockstep_rows" in names:
        assert any(f.startswith("lockstep flight") for f in figures)
    for row in rows:
        for key in ("median", "spread"):
            assert isinstance(row[key], (int, float)) and math.isfinite(row[key]), (row["figure"], key)
        for key in ("reference_median", "ratio"):
            v = row[key]
            assert v is None or (isinstance(v, (int, float)) and math.isfinite(v)), (row["figure"], key)
        assert row["figure"] in r.stdout, "every row is in the printed table"
