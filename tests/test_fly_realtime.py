"""Integration: real-time flights (no lockstep) against the bundled vehicle in a child process,
at 100 Hz and 250 Hz setpoints. Correctness is asserted (the flight completes, tracks, logs
every tick); the loop's timing - achieved rate, deadline misses, lateness, jitter - is reported,
not asserted: on a shared 2-core machine it is the machine's, not the code's. Run with -s.
"""
from __future__ import annotations

import pytest

from quadlink.companion.mission import Outcome
from quadlink.companion.offboard import fly

from test_fly_support import fly_config, vehicle_process

DURATION_S = 8.0
RESULTS: list[tuple] = []


@pytest.fixture(scope="module", autouse=True)
def report():
    yield
    if RESULTS:
        print("\n\nreal-time flights, absmc-ext, disturbed_unknown_drag helix, rate setpoints, "
              f"{DURATION_S:g} s (steady window 6-12 s)")
        print(f"{'rate':>6} {'achieved':>9} {'misses':>7} {'late p50':>9} {'p99':>7} {'max':>7} "
              f"{'jitter':>7} {'stale':>6} {'steady RMS':>11}")
        for rate, lp, steady in RESULTS:
            print(f"{rate:6.0f} {lp['achieved_hz']:9.2f} {lp['deadline_misses']:7d} "
                  f"{lp['lateness_p50_ms']:7.3f}ms {lp['lateness_p99_ms']:5.2f}ms "
                  f"{lp['lateness_max_ms']:5.2f}ms {lp['jitter_ms']:5.3f}ms {lp['stale_ticks']:6d} "
                  f"{1e3 * steady:9.2f}mm")


@pytest.mark.slow
@pytest.mark.parametrize("rate_hz", [pytest.param(100.0, marks=pytest.mark.soak), 250.0])
def test_real_time_flight(rate_hz, tmp_path):
    with vehicle_process("disturbed_unknown_drag", lockstep=False) as (proc, port):
        cfg = fly_config(port, tmp_path, controller="absmc-ext", scenario="disturbed_unknown_drag",
                         setpoint="rates", rate_hz=rate_hz, duration_s=DURATION_S, mission=dict(want_lockstep=True))
        res = fly(cfg)
        assert proc.poll() is None, "the vehicle died"
    assert res.outcome is Outcome.COMPLETED, (res.reason, res.events[-5:])
    assert not res.lockstep, "a real-time vehicle was taken for a lockstep one"
    m = res.metrics
    # steady RMS measured at 250 Hz: 41.9-42.4 mm in three runs, 36.7-45.0 mm in three more run
    # side by side with a lockstep test (191-198 Hz achieved, 835-935 deadlines missed); 1.5x
    assert not m["diverged"] and m["steady_rms_error_m"] < 0.065
    loop = m["flight"]["loop"]
    # every tick of the trajectory is logged unless telemetry was stale (then the last safe
    # setpoint is repeated and nothing is logged); a stall can skip deadlines
    rows = len(res.log["t"])
    assert rows + loop["stale_ticks"] + loop["deadline_misses"] >= 0.95 * DURATION_S * rate_hz
    RESULTS.append((rate_hz, loop, m["steady_rms_error_m"]))
