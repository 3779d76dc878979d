"""`quadlink demo`, run exactly as the README says: no arguments, in a fresh directory."""
from __future__ import annotations

import json
import subprocess
import time

import pytest

from test_fly_failures import quadlink_cmd
from test_fly_support import ENV


@pytest.mark.slow
def test_quadlink_demo_flies_and_writes_figures_in_under_a_minute(tmp_path):
    t0 = time.monotonic()
    r = subprocess.run(quadlink_cmd() + ["demo"], capture_output=True, text=True, env=ENV,
                       cwd=tmp_path, timeout=120)
    wall = time.monotonic() - t0
    assert r.returncode == 0, r.stdout + r.stderr
    out = r.stdout
    assert "steady RMS" in out and "absmc-ext" in out and "(MAVLink)" in out and "(offline)" in out
    assert "outcome: completed (exit 0)" in out and "lockstep at 100 Hz" in out
    assert "figures: quadlink-demo/figures/" in out
    for name in ("path_3d.png", "error.png", "commands.png", "estimates.png"):
        assert (tmp_path / "quadlink-demo" / "figures" / name).stat().st_size > 10_000
    for name in ("flight.csv", "flight.tlog", "metrics.json", "events.log"):
        assert (tmp_path / "quadlink-demo" / name).exists()
    m = json.loads((tmp_path / "quadlink-demo" / "metrics.json").read_text())
    # lockstep: 28.97 mm in three runs; 1.5x, as the figure moves with the disturbance's phase
    # when offboard begins (another phase: 36.7 against 43.3 mm for absmc, tests/test_fly_lockstep.py)
    assert m["controller"] == "absmc-ext" and not m["diverged"] and m["steady_rms_error_m"] < 0.0435
    print(f"\nquadlink demo: {wall:.1f} s wall, steady RMS {1e3 * m['steady_rms_error_m']:.1f} mm")
    assert wall < 60
