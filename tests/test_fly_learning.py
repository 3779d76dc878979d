"""--learn-hover and --velocity-from-position through the whole flight loop, against the
bundled vehicle in lockstep over UDP: the vehicle serves its true hover thrust, so the
learner must stay on it (a wrong sign, frame or scale in what it is fed walks it to its
bound), and the flight must track within 1.5x of what it does with them (0.94 mm; 0.38 mm
without)."""
from __future__ import annotations

import pytest

from quadlink.companion.hover import HoverLearnConfig, HoverLearner
from quadlink.companion.offboard import fly
from quadlink.companion.outcome import Outcome
from test_fly_support import fly_config, vehicle_thread

DURATION_S = 12.0


def flight(tmp_path, **kw):
    with vehicle_thread("nominal", lockstep=True) as server:
        res = fly(fly_config(server.ports["api"], tmp_path, duration_s=DURATION_S, **kw))
    assert res.outcome is Outcome.COMPLETED, (res.reason, res.events)
    return res.metrics


def test_the_learned_hover_thrust_stays_on_the_vehicles_truth(tmp_path, monkeypatch):
    """Judged at every tick once believed, not only at the end: in the descent from take-off
    to the helix the vertical acceleration is what keeps the estimate on the truth (fed the
    vertical velocity with the wrong sign it strays 3.8e-4 here; right, 1e-5)."""
    believed = []
    update = HoverLearner.update

    def recording(self, now, *sample):
        hover = update(self, now, *sample)
        if now - self._t0 >= self.cfg.warmup_s:
            believed.append(hover)
        return hover

    plain = flight(tmp_path / "plain")
    monkeypatch.setattr(HoverLearner, "update", recording)
    learned = flight(tmp_path / "learned", hover_learn=HoverLearnConfig(enabled=True),
                     compensation=dict(velocity_from_position_s=1.0))
    loop = learned["flight"]["loop"]
    assert loop["hover_thrust_autopilot"] == pytest.approx(plain["flight"]["loop"]["hover_thrust"])
    # measured 0.2496327 learned against 0.2496303 served (1e-5)
    assert loop["hover_thrust"] == pytest.approx(loop["hover_thrust_autopilot"], rel=5e-5)
    assert len(believed) > 500
    assert max(abs(h - loop["hover_thrust_autopilot"]) for h in believed) <= 1e-4
    assert plain["flight"]["loop"]["hover_thrust_autopilot"] is None  # off unless asked for
    # measured 0.94 mm learning against 0.38 mm without (lockstep: the same every run): 1.5x
    assert plain["steady_rms_error_m"] <= 1.5 * 0.38e-3, plain["steady_rms_error_m"]
    assert learned["steady_rms_error_m"] <= 1.5 * 0.94e-3, learned["steady_rms_error_m"]


def read_log(d):
    import numpy as np
    from quadlink.companion.flightlog import CSV_NAME
    return np.genfromtxt(d / CSV_NAME, delimiter=",", names=True)


def test_the_integral_trim_removes_bscs_downwind_offset_and_scores_on_the_true_reference(tmp_path):
    """bsc has no integral action: in the wind scenario's steady push it sits downwind
    (124.5 mm here). --track-integral gives it a shifted reference until it sits on the real one;
    the log and the metrics still score against the real reference."""
    def wind(name, **kw):
        with vehicle_thread("wind", lockstep=True) as server:
            res = fly(fly_config(server.ports["api"], tmp_path / name, controller="bsc", scenario="wind",
                                 duration_s=DURATION_S, **kw))
        assert res.outcome is Outcome.COMPLETED, (res.reason, res.events)
        return res.metrics, read_log(tmp_path / name)
    plain, plain_log = wind("plain")
    trimmed, log = wind("trimmed", compensation=dict(track_integral_per_s=0.5))
    assert trimmed["steady_rms_error_m"] <= 0.3 * plain["steady_rms_error_m"]  # 21.4 vs 124.5 mm
    assert (plain_log["trim_x"] == 0).all() and (plain_log["trim_y"] == 0).all()
    assert plain["flight"]["loop"]["track_integral_m"] is None
    assert trimmed["flight"]["loop"]["track_integral_m"] == pytest.approx([log[f"trim_{a}"][-1] for a in "xyz"])
    # the wind blows the vehicle towards +x, +y: the law is given a reference upwind of the real one
    assert log["trim_x"][-1] < -0.01 and log["trim_y"][-1] < -0.01
    # scored on the real reference: the vehicle sits on it, not on the shifted one it was given
    steady = log["t"] >= DURATION_S / 2
    for a in ("x", "y"):
        assert abs(log[f"e{a}_m"][steady].mean()) < 0.2 * abs(log[f"trim_{a}"][steady].mean())
    assert log["ex_m"] == pytest.approx(log["x"] - log["x_ref"], abs=1e-6)
