"""Every registered law on every bundled scenario, flown by the compiled offline engine and cut
down to what pins a flight: tests/fixtures/law_flights.npz, checked by tests/test_law_fixture.py.

Per flight: the vehicle's position, attitude and the command (thrust, moments, desired angles
and rates) every SAMPLE_S of simulated time, the last control tick's whole log row (every
estimate the law logs), and the metrics' numbers. A flight that differs anywhere differs in
these: a law's error, however small, moves the vehicle and so the position from then on.

Re-record (python -m tests.law_flights) only for a deliberate change of the numerics (a
corrected law, a new physics model, a new scenario or law), and say so in the commit: never to
make a refactor pass, which must fly the recorded flights to 1e-9 as they are.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

import controllers
from quadlink.offline.results import LOG_FIELDS
from quadlink.offline.scenarios import load_scenario, scenario_names
from quadlink.offline.simulate import simulate

FIXTURE = Path(__file__).parent / "fixtures" / "law_flights.npz"
SAMPLE_S = 0.5
SERIES = ("x", "y", "z", "phi", "theta", "psi", "thrust_n", "mx_nm", "my_nm", "mz_nm",
          "phi_d", "theta_d", "p_d", "q_d", "r_d")


def key(law: str, scenario: str) -> str:
    return f"{law}/{scenario}"


def summary(law: str, scenario) -> dict:
    """name -> float64 array: the pinned parts of one flight (module docstring)."""
    res = simulate(law, scenario)
    log = res.log
    t = log["t"]
    step = max(1, int(round(SAMPLE_S / (t[1] - t[0])))) if t.size > 1 else 1
    series = np.vstack([log[f][::step] for f in SERIES])
    last = np.array([log[f][-1] for f in LOG_FIELDS])
    met = np.array([float(v) for k, v in sorted(res.metrics.items())  # (every number but the wall time)
                    if isinstance(v, (bool, int, float)) and k != "wall_s"])
    return {"series": series, "last": last, "metrics": met}


def record() -> dict:
    out = {}
    for name in scenario_names():
        scn = load_scenario(name)
        for law in controllers.NAMES:
            for part, arr in summary(law, scn).items():
                out[f"{key(law, name)}:{part}"] = arr
    return out


def main() -> int:
    arrays = record()
    FIXTURE.parent.mkdir(exist_ok=True)
    np.savez_compressed(FIXTURE, **arrays)
    print(f"wrote {FIXTURE} ({FIXTURE.stat().st_size / 1024:.0f} KiB, "
          f"{len(arrays) // 3} flights)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
