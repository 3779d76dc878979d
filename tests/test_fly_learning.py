"""--learn-hover and --velocity-from-position through the whole flight loop, against the
bundled vehicle in lockstep over UDP: the vehicle serves its true hover thrust, so the
learner must stay on it (a wrong sign, frame or scale in what it is fed walks it to its
bound), and the flight must track as well as without either."""
from __future__ import annotations

import pytest

from quadlink.companion.hover import HoverLearnConfig
from quadlink.companion.offboard import fly
from quadlink.companion.outcome import Outcome
from test_fly_support import fly_config, vehicle_thread

DURATION_S = 12.0


def flight(tmp_path, **kw):
    with vehicle_thread("nominal", lockstep=True) as server:
        res = fly(fly_config(server.ports["api"], tmp_path, duration_s=DURATION_S, **kw))
    assert res.outcome is Outcome.COMPLETED, (res.reason, res.events)
    return res.metrics


def test_the_learned_hover_thrust_stays_on_the_vehicles_truth(tmp_path):
    plain = flight(tmp_path / "plain")
    learned = flight(tmp_path / "learned", hover_learn=HoverLearnConfig(enabled=True),
                     velocity_from_position_s=1.0)
    loop = learned["flight"]["loop"]
    assert loop["hover_thrust_autopilot"] == pytest.approx(plain["flight"]["loop"]["hover_thrust"])
    assert loop["hover_thrust"] == pytest.approx(loop["hover_thrust_autopilot"], rel=0.01)
    assert plain["flight"]["loop"]["hover_thrust_autopilot"] is None  # off unless asked for
    assert learned["steady_rms_error_m"] <= 1.5 * plain["steady_rms_error_m"] + 1e-3
