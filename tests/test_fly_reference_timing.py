"""Integration: with latency compensation, the law is given the reference at the instant its
predicted state describes (when the setpoint acts), and each logged row compares the estimate
with the reference at the estimate's own instant. Either taken at the tick's time instead
shows as a lag along the helix: the vehicle running the horizon behind its reference, or a
logged error that counts the telemetry's age as tracking error.

Real time against the bundled vehicle with a 40 ms rate-loop delay, told to the predictor; the
lag is fitted against the simulator's ground truth (HIL_STATE_QUATERNION, logged at each
estimate's instant). A latency the stamps do not show (telemetry describing the state L before
its stamp says) is invisible to this as to the predictor: it is told, as the rate loop's is."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from quadlink.companion.mission import Outcome
from quadlink.companion.offboard import fly
from quadlink.companion.predict import PredictConfig

from imperfect_vehicle import imperfect_config
from test_fly_support import fly_config, vehicle_process

RATE_DELAY_S = 0.04
LAG_MAX_S = 0.012


def _lag_s(err: np.ndarray, ref_vel: np.ndarray) -> float:
    """The time a tracking error along x and y amounts to: err = c + lag * v (least squares
    over both axes, each with its own constant)."""
    n = len(err)
    a = np.zeros((2 * n, 3))
    a[:n, 0], a[n:, 1] = 1.0, 1.0
    a[:n, 2], a[n:, 2] = ref_vel[:, 0], ref_vel[:, 1]
    b = np.concatenate([err[:, 0], err[:, 1]])
    coef, *_ = np.linalg.lstsq(a, b, rcond=None)
    return -float(coef[2])  # behind the reference: err = -lag * v


@pytest.mark.slow
def test_reference_instants_leave_no_lag_along_the_helix(tmp_path):
    cfg_file = imperfect_config(tmp_path, rate_loop_delay_s=RATE_DELAY_S)
    with vehicle_process("nominal", lockstep=False, config=cfg_file) as (proc, port):
        cfg = fly_config(port, tmp_path / "log", controller="absmc-ext", duration_s=10.0,
                         predict=replace(PredictConfig(), extra_s=RATE_DELAY_S))  # capped at 0.1 s + it
        res = fly(cfg)
        assert proc.poll() is None, "the vehicle died"
    assert res.outcome is Outcome.COMPLETED, (res.reason, res.events[-5:])
    log = res.log
    t = np.asarray(log["t"], float)
    s = t >= 4.0
    ref = np.column_stack([log["x_ref"], log["y_ref"]]).astype(float)
    tru = np.column_stack([log["truth_x"], log["truth_y"]]).astype(float)
    v = np.column_stack([log["vx_ref"], log["vy_ref"]]).astype(float)
    ok = s & np.all(np.isfinite(tru), axis=1)
    assert ok.sum() > 400, "too few rows with the truth beside them"
    assert np.sqrt(np.mean(np.sum(v[ok] ** 2, axis=1))) > 0.3, "the helix is not moving: no lag to see"
    lag_truth = _lag_s(tru[ok] - ref[ok], v[ok])
    # each row's reference instant: the estimate's age, seen from the log's own clocks (arrival
    # minus stamp, beyond its fastest over the flight)
    off = np.asarray(log["t_companion_s"], float) - np.asarray(log["t_position_s"], float)
    age = off - off.min()
    ref_age = np.asarray(log["ref_age_s"], float)
    print(f"truth {1e3 * lag_truth:.1f} ms behind the reference; estimate age p50 "
          f"{1e3 * np.median(age[ok]):.1f} ms, logged {1e3 * np.median(ref_age[ok]):.1f} ms")
    assert abs(lag_truth) < LAG_MAX_S, f"the vehicle runs {1e3 * lag_truth:.0f} ms behind its reference"
    # the companion's age counts from the fastest arrival, the log's from the fastest tick after
    # one: the two differ by a constant, the phase between the vehicle's stream and the ticks
    # (0-10 ms at 100 Hz, fixed within a flight)
    d = ref_age[ok] - age[ok]
    assert np.std(d) < 0.0005 and -0.0005 < np.median(d) < 0.011, \
        f"rows' references are not at their estimates' instants (age logged - seen: p50 " \
        f"{1e3 * np.median(d):.2f} ms, sd {1e3 * np.std(d):.2f} ms)"
