"""What real PX4 and ArduCopter SITL do to the companion, as a sans-I/O fake on a fake clock:
a cold estimator (no position for 40 s, GPS acquiring, pre-arm failures said by the
autopilot), a local origin above the ground, the autopilot's version, and a disarm refused
until the autopilot is sure it has landed (it then disarms by itself)."""
from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from quadlink.companion.mission import Outcome, Phase
from test_companion_mission import PX4_LAND, FakePX4, Pair, mission

SENSORS = (mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink2.MAV_SYS_STATUS_SENSOR_GPS
           | mavlink2.MAV_SYS_STATUS_AHRS | mavlink2.MAV_SYS_STATUS_PREARM_CHECK)
PREARM_TEXT = "Preflight Fail: ekf2 missing data"


def version_word(major, minor, patch):
    return (major << 24) | (minor << 16) | (patch << 8) | 255


class ColdPX4(FakePX4):
    """FakePX4 as a real autopilot after boot: for `ready_s` no LOCAL_POSITION_NED, the GPS
    acquiring, SYS_STATUS with GPS, AHRS and the pre-arm check unhealthy, a pre-arm text every
    10 s and arming refused; its local origin `origin_m` above the ground (z on the ground is
    +origin_m, HOME_POSITION says so); AUTOPILOT_VERSION `version`; and, with
    `disarm_refused_s`, a disarm refused until it has been that long on the ground."""

    def __init__(self, *, ready_s=0.0, origin_m=0.0, version=(1, 15, 4), disarm_refused_s=None,
                 auto_disarm_s=0.5, **kw):
        super().__init__(**kw)
        self.ready_s, self.origin_m, self.version = ready_s, origin_m, version
        self.disarm_refused_s, self.auto_disarm_s = disarm_refused_s, auto_disarm_s
        self.next_slow = 0.0
        self.next_text = 0.0
        self.disarm_refusals = 0

    def ready(self, now):
        return now >= self.ready_s

    def handle(self, msg, now):
        if msg.get_type() == "COMMAND_LONG":
            c = msg.command
            if c == mavlink2.MAV_CMD_REQUEST_MESSAGE and int(msg.param1) == mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                if self.version is None:
                    return [self._ack(c, mavlink2.MAV_RESULT_UNSUPPORTED)]
                return [self._ack(c, 0), mavlink2.MAVLink_autopilot_version_message(
                    0, version_word(*self.version), 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0)]
            if c == mavlink2.MAV_CMD_GET_HOME_POSITION:
                return [self._ack(c, 0), self._home()] if self.ready(now) else [self._ack(c, 1)]
            if c == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM and msg.param1 == 1.0 and not self.ready(now):
                return [self._text("Arming denied: " + PREARM_TEXT), self._ack(c, mavlink2.MAV_RESULT_DENIED)]
            if (c == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM and msg.param1 == 0.0 and self.armed
                    and self.disarm_refused_s is not None
                    and (self.ground_since is None or now - self.ground_since < self.disarm_refused_s)):
                self.disarm_refusals += 1
                return [self._ack(c, mavlink2.MAV_RESULT_FAILED)]
        return super().handle(msg, now)

    def _home(self):
        return mavlink2.MAVLink_home_position_message(0, 0, 0, 0.0, 0.0, self.origin_m, [1, 0, 0, 0], 0, 0, 0, 0)

    def tick(self, now):
        out = []
        for m in super().tick(now):
            if m.get_type() == "LOCAL_POSITION_NED":
                if not self.ready(now):
                    continue
                m.z += self.origin_m
            out.append(m)
        if now >= self.next_slow:
            self.next_slow = now + 1.0
            f = min(1.0, now / self.ready_s) if self.ready_s > 0 else 1.0
            fix = (mavlink2.GPS_FIX_TYPE_NO_FIX if f < 0.5 else mavlink2.GPS_FIX_TYPE_2D_FIX if f < 1.0
                   else mavlink2.GPS_FIX_TYPE_3D_FIX)
            out.append(mavlink2.MAVLink_gps_raw_int_message(0, fix, 0, 0, 0, 0, 0, 0, 0, int(12 * f)))
            health = SENSORS if self.ready(now) else SENSORS & ~(mavlink2.MAV_SYS_STATUS_SENSOR_GPS | mavlink2.MAV_SYS_STATUS_AHRS
                                                                 | mavlink2.MAV_SYS_STATUS_PREARM_CHECK)
            out.append(mavlink2.MAVLink_sys_status_message(SENSORS, SENSORS, health, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0))
        if not self.ready(now) and now >= self.next_text:
            self.next_text = now + 10.0
            out.append(self._text(PREARM_TEXT))
        return out


def test_a_cold_autopilot_is_waited_for_with_progress_naming_what_is_missing():
    v = ColdPX4(ready_s=40.0)
    p = Pair(mission(), v)  # the default preflight timeout (90 s)
    fin = p.run()
    assert fin is not None and fin.outcome is Outcome.COMPLETED, p.notices()[-5:]
    arm_t = next(t for t, c in v.commands if c == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM)
    assert 40.0 <= arm_t < 43.0  # armed once the estimator was ready, not before
    progress = [n for n in p.notices() if n.startswith("preflight: waited")]
    assert len(progress) >= 7  # every 5 s of the 40
    first = progress[0]
    assert "no LOCAL_POSITION_NED" in first and "GPS no fix" in first and PREARM_TEXT in first
    assert "unhealthy: GPS, AHRS" in first and "pre-arm checks do not pass yet" in first
    assert any("GPS 2d fix" in n for n in progress)  # the fix as it came


def test_a_cold_autopilot_that_never_gets_ready_gives_up_with_the_list():
    p = Pair(mission(preflight_timeout_s=20.0), ColdPX4(ready_s=1e9))
    fin = p.run()
    assert fin.outcome is Outcome.ABORTED and p.now == pytest.approx(20.0, abs=0.05)
    assert fin.reason.startswith("preflight checks failed after 20 s: no LOCAL_POSITION_NED")
    for what in ("GPS no fix, 0 satellites", "unhealthy: GPS, AHRS", PREARM_TEXT):
        assert what in fin.reason, fin.reason
    assert not p.v.armed


def test_streams_are_asked_for_again_while_telemetry_is_missing():
    p = Pair(mission(preflight_timeout_s=30.0), ColdPX4(ready_s=1e9))
    p.run()
    asks = [t for t, kind in p.sent if kind == "COMMAND_LONG"]
    assert asks  # (COMMAND_LONG covers the interval requests)
    intervals = [a.msg for _, a in p.actions if hasattr(a, "msg") and a.msg.get_type() == "COMMAND_LONG"
                 and a.msg.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
                 and int(a.msg.param1) == mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED]
    assert len(intervals) >= 5  # at the start and every 5 s since


def test_heights_are_from_the_take_off_point_not_the_estimators_origin():
    v = ColdPX4(origin_m=1.5)  # the origin 1.5 m above the ground, as PX4's EKF can have it
    p = Pair(mission(takeoff_alt_m=2.0), v)
    v.params["MIS_TAKEOFF_ALT"] = 2.0
    fin = p.run()
    assert fin.outcome is Outcome.COMPLETED, fin.reason
    assert p.m.tel.takeoff_z_ned == pytest.approx(1.5)
    assert p.m.tel.home_z_ned == pytest.approx(1.5)
    assert p.m.history[-1][2] == "disarmed"


def test_torque_is_refused_at_once_by_version_with_what_to_use_instead():
    p = Pair(mission(setpoint="torque"), ColdPX4(version=(1, 15, 4)))
    fin = p.run()
    assert fin.outcome is Outcome.NOT_CONFIGURED and fin.outcome.exit_code == 2
    assert "PX4 v1.15.4" in fin.reason and "removed in v1.14" in fin.reason
    assert "--setpoint rates or attitude" in fin.reason
    assert p.now < 2.0 and not p.v.armed
    assert "autopilot version: PX4 1.15.4" in p.notices()


@pytest.mark.parametrize("version, setpoint", [((1, 13, 3), "torque"), ((1, 15, 4), "rates"), (None, "torque")])
def test_setpoint_levels_the_version_accepts_fly(version, setpoint):
    p = Pair(mission(setpoint=setpoint), ColdPX4(version=version))
    fin = p.run()
    assert fin.outcome is Outcome.COMPLETED, fin.reason
    if version is None:
        assert any("did not say its version" in n for n in p.notices())
    else:
        from quadlink.companion.telemetry import AutopilotVersion
        assert p.m.tel.version == AutopilotVersion(*version, 255)


def test_a_refused_disarm_is_retried_on_the_ground_and_the_autopilots_own_disarm_completes():
    # Refuses (FAILED) until 3 s on the ground, and disarms by itself after 6 s there.
    v = ColdPX4(disarm_refused_s=3.0, auto_disarm_s=6.0)
    p = Pair(mission(), v)
    fin = p.run()
    assert fin.outcome is Outcome.COMPLETED, fin.reason
    assert p.m.history[-1][2] == "disarmed" and not v.armed
    assert v.disarm_refusals >= 1
    assert any(n.startswith("disarm refused") for n in p.notices())
    events = [h[2] for h in p.m.history]
    assert "disarm_failed" not in events


def test_an_autopilot_that_never_disarms_is_not_a_completed_flight():
    v = ColdPX4(disarm_refused_s=1e9, auto_disarm_s=1e9)
    p = Pair(mission(disarm_timeout_s=8.0), v)
    fin = p.run()
    assert fin.outcome is Outcome.ABORTED and "still armed 8 s after landing" in fin.reason
    assert v.armed and v.mode == PX4_LAND


def test_landed_needs_on_ground_held_for_a_while():
    p = Pair(mission(landed_hold_s=1.0), ColdPX4(auto_disarm_s=1e9))
    p.run(stop=lambda pr: pr.m.phase is Phase.DISARMING)
    landing_t = next(t for t, ph, ev, nxt in p.m.history if nxt is Phase.LANDING)
    landed_t = next(t for t, ph, ev, nxt in p.m.history if ev == "landed")
    # the fake descends 2 m at 0.5 m/s: on the ground at ~4 s, landed 1 s later
    assert landed_t - landing_t == pytest.approx(5.0, abs=0.2)
