"""PX4's take-off altitude (MIS_TAKEOFF_ALT), which NAV_TAKEOFF climbs to: the mission writes
the flight's --takeoff-alt there before arming and waits for the autopilot to report it.

Before, the PARAM_SET was sent once as the take-off began and its echo never checked: over a
lossy link it was sometimes lost and PX4 climbed to its own default (2.5 m), so the flight
started 1.5 m above where it was asked to, without a word. Sans-I/O, on the fake PX4 of
test_companion_mission with messages dropped on purpose (the write, its echo, every echo), and
over seeded random loss; the bundled vehicle over a lossy relay is flown in
test_reliability_link.py."""
from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from quadlink.companion.mission import Outcome, Phase

from test_companion_mission import FakePX4, Pair, mission

ALT = 2.0  # the flight's take-off altitude; the fake PX4's own MIS_TAKEOFF_ALT is 2.5


def is_takeoff_alt(msg, kind):
    return msg.get_type() == kind and msg.param_id == "MIS_TAKEOFF_ALT"


class Dropping(Pair):
    """A Pair that drops the first `n` messages matching `to_vehicle` / `to_companion`."""

    def __init__(self, m, v, *, to_vehicle=None, to_companion=None, n=1, **kw):
        super().__init__(m, v, **kw)
        self.rules = {"v": [to_vehicle, n], "c": [to_companion, n]}
        self.dropped = {"v": 0, "c": 0}

    def _drop(self, side, msg):
        pred, left = self.rules[side]
        if pred is not None and left > 0 and pred(msg):
            self.rules[side][1] -= 1
            self.dropped[side] += 1
            return True
        return False

    def _to_vehicle(self, msg):
        if self._drop("v", msg):
            self.sent.append((self.now, msg.get_type()))
            return
        super()._to_vehicle(msg)

    def _to_companion(self, msg):
        if not self._drop("c", msg):
            super()._to_companion(msg)


def sent_times(p, kind):
    return [t for t, a in p.actions if hasattr(a, "msg") and is_takeoff_alt(a.msg, kind)]


def command_times(p, command):
    return [t for t, a in p.actions if hasattr(a, "msg") and a.msg.get_type() == "COMMAND_LONG"
            and a.msg.command == command]


@pytest.mark.parametrize("side", ["write", "echo"])
def test_a_lost_write_or_echo_is_resent_and_nothing_arms_or_takes_off_before_the_echo(side):
    drop = {"to_vehicle": lambda m: is_takeoff_alt(m, "PARAM_SET")} if side == "write" else \
        {"to_companion": lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "MIS_TAKEOFF_ALT"
         and abs(m.param_value - ALT) < 1e-3}
    v = FakePX4()
    p = Dropping(mission(takeoff_alt_m=ALT), v, **drop)
    fin = p.run()
    assert fin.outcome is Outcome.COMPLETED, fin.reason
    assert sum(p.dropped.values()) == 1
    writes = sent_times(p, "PARAM_SET")
    assert len(writes) == 2 and writes[1] - writes[0] == pytest.approx(0.3, abs=0.011)  # param_retry_s
    confirmed = next(t for t, a in p.actions if getattr(a, "text", "").startswith("MIS_TAKEOFF_ALT set to 2"))
    assert confirmed >= writes[1]
    assert min(command_times(p, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM)) >= confirmed
    assert min(command_times(p, mavlink2.MAV_CMD_NAV_TAKEOFF)) >= confirmed
    assert v.target_alt == ALT  # the fake climbs to MIS_TAKEOFF_ALT as it was at NAV_TAKEOFF
    # what the flight changed is put back at the end (quadlink.companion.restore)
    assert p.m.prm.changed["MIS_TAKEOFF_ALT"] == (2.5, ALT)


class SilentWrites(FakePX4):
    """Applies a PARAM_SET of the take-off altitude but never echoes it (or refuses it:
    `refuse`, keeping its own value); still answers reads."""

    def __init__(self, *, refuse=False, deaf=False, **kw):
        super().__init__(**kw)
        self.refuse, self.deaf = refuse, deaf

    def handle(self, msg, now):
        if msg.get_type() in ("PARAM_SET", "PARAM_REQUEST_READ") and msg.param_id == "MIS_TAKEOFF_ALT":
            if self.deaf:
                return []
            if msg.get_type() == "PARAM_SET":
                if not self.refuse:
                    self.params["MIS_TAKEOFF_ALT"] = msg.param_value
                return []
        return super().handle(msg, now)


def test_a_write_never_echoed_is_read_back_and_flown_when_it_reports_the_value():
    v = SilentWrites()
    p = Pair(mission(takeoff_alt_m=ALT), v)
    fin = p.run()
    assert fin.outcome is Outcome.COMPLETED, fin.reason
    assert len(sent_times(p, "PARAM_SET")) == 4  # param_attempts
    assert any("confirmed by reading it back" in n for n in p.notices()), p.notices()
    assert v.target_alt == ALT


def test_a_refused_write_stops_before_arming_naming_the_parameter_and_the_fix():
    v = SilentWrites(refuse=True)
    p = Pair(mission(takeoff_alt_m=ALT), v)
    fin = p.run()
    assert fin.outcome is Outcome.REFUSED and fin.outcome.exit_code == 5
    assert "MIS_TAKEOFF_ALT=2 could not be confirmed" in fin.reason and "reports 2.5" in fin.reason
    assert "param set MIS_TAKEOFF_ALT 2" in fin.reason
    assert p.phases() == [Phase.DONE] and not command_times(p, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM)
    assert not v.armed and v.target_alt is None
    # the value before is still put back at the end (the write may have landed)
    assert p.m.prm.changed["MIS_TAKEOFF_ALT"] == (2.5, ALT)


def test_an_autopilot_that_never_answers_about_it_is_not_armed():
    v = SilentWrites(deaf=True)
    p = Pair(mission(takeoff_alt_m=ALT), v)
    fin = p.run()
    assert fin.outcome is Outcome.ABORTED and fin.outcome.exit_code == 7
    assert "no echo and no answer" in fin.reason and "param set MIS_TAKEOFF_ALT 2" in fin.reason
    assert not v.armed and not command_times(p, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM)
    assert p.now < 5.0  # the parameter timeout twice (write, read-back), not the preflight's 90 s


def test_nothing_is_written_when_the_autopilot_already_has_the_altitude():
    v = FakePX4()
    v.params["MIS_TAKEOFF_ALT"] = ALT
    p = Pair(mission(takeoff_alt_m=ALT), v)
    assert p.run().outcome is Outcome.COMPLETED
    assert not sent_times(p, "PARAM_SET") and "MIS_TAKEOFF_ALT" not in p.m.prm.changed


def test_over_a_lossy_link_every_seed_takes_off_to_the_flights_altitude():
    """20 % loss each way, 30 seeds (0.3 s in all), up to the start of priming. Before the fix
    4 of them (seeds 3, 12, 19, 28) lost the one write and climbed to the fake's own 2.5 m."""
    wrong = []
    for seed in range(30):
        v = FakePX4()
        p = Pair(mission(takeoff_alt_m=ALT, command_attempts=10, param_attempts=10), v, loss=0.2, seed=seed)
        p.run(stop=lambda p: p.m.phase is Phase.PRIMING)
        if p.m.phase is not Phase.PRIMING or v.target_alt != ALT:
            wrong.append((seed, p.m.phase, v.target_alt, p.m.reason))
    assert not wrong, wrong
