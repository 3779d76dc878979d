"""Helpers for the sweep tests (test_sweep*.py): small, short sweep specs written to a temporary
folder, the CLI as a real process, and the dataset read back as sorted rows. No tests here."""
from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "PYTHONPATH": str(REPO), "MAVLINK20": "1"}

# 3 s flights, control at 250 Hz: about a tenth of a second each, yet every quantity varies
SMALL = """\
[sweep]
name = "small"
base_scenario = "disturbed"
controllers = ["bsc", "absmc-ext"]
flights = {flights}
seed = 7
duration_s = 3.0
steady_from_s = 1.5
success_steady_rms_m = 0.2

[vary]
mass_scale = {{ dist = "uniform", low = 0.8, high = 1.2 }}
drag_pos_scale = {{ dist = "loguniform", low = 1.0, high = 500.0 }}
disturbance_amp_scale = {{ dist = "truncnormal", mean = 1.0, std = 0.5, low = 0.0, high = 2.0 }}
noise_pos_m = {{ dist = "uniform", low = 0.0, high = 0.005 }}
control_rate_hz = {{ dist = "choice", values = [200, 250] }}
initial_dx_m = {{ dist = "uniform", low = -0.3, high = 0.3 }}
control_delay_s = 0.002
{extra}
"""


def write_spec(folder: Path, flights: int = 4, extra: str = "", text: str | None = None,
               name: str = "small.toml") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(text if text is not None else SMALL.format(flights=flights, extra=extra))
    return path


def quadlink(*args, timeout: float = 120.0, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "quadlink", *map(str, args)], env=ENV, cwd=REPO,
                          capture_output=True, text=True, timeout=timeout, **kw)


def quadlink_here(*args) -> subprocess.CompletedProcess:
    """The CLI's own entry (quadlink.cli.main.main) run in this process, its output captured:
    the command's whole path but the interpreter's start (~2 s of imports and cached machine
    code a process). For what needs no process of its own: not signals, workers or locks held."""
    import contextlib
    import io
    from quadlink.cli.main import main
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in args])
    return subprocess.CompletedProcess(args, code, out.getvalue(), err.getvalue())


def rows(out: Path) -> list[dict]:
    import pyarrow.parquet as pq
    t = pq.read_table(Path(out) / "flights")
    return sorted(t.to_pylist(), key=lambda r: (r["flight_id"], r["controller"]))


def same_rows(a: list[dict], b: list[dict]) -> bool:
    """Equal field for field, NaN equal to NaN."""
    def eq(x, y):
        return x == y or (isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y))
    return len(a) == len(b) and all(ra.keys() == rb.keys() and all(eq(ra[k], rb[k]) for k in ra)
                                    for ra, rb in zip(a, b))
