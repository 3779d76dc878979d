"""What real ArduCopter 4.7 and PX4 1.15 SITL do that a companion must cope with, taught to
the bundled vehicle and flown here without a network (SimVehicle: physics, inner loops,
autopilot; fake clock = the step count):

- ArduCopter LOITER / ALT_HOLD take their climb rate from the pilot's throttle (no RC:
  minimum, a descent at PILOT_SPEED_DN); BRAKE and GUIDED hold; LAND descends faster above
  LAND_ALT_LOW, disarms itself once its land detector is sure, and refuses a disarm before;
- the estimator: no position for a while after boot (texts, GPS fix, EKF_STATUS_REPORT,
  arming refused), and a local origin above the take-off point;
- EXTENDED_SYS_STATE's landed state and the heartbeat's armed flag, both personalities;
- AUTOPILOT_VERSION from the configured version, PX4 >= 1.14 rejecting torque setpoints;
- PX4 Hold / Land / COM_DISARM_LAND;
- a reboot's silence and restarted clock, and a brown-out in flight.
"""
import dataclasses
import math
import os

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as apm  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from sim_bridge.autopilot import Mode  # noqa: E402
from sim_bridge.server import SimVehicle  # noqa: E402
from sim_bridge.vehicle_config import load_sim_config  # noqa: E402
from test_vehicle_autopilot import cmd, texts, wire  # noqa: E402

GUIDED, LOITER, LAND, ALT_HOLD, BRAKE = 4, 5, 9, 2, 17
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
ACCEPTED, FAILED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_FAILED
TEMP_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
NAN = float("nan")


def config(autopilot="px4", **sections):
    """The default sim.toml with some of its tables changed: config(estimator={...})."""
    cfg = load_sim_config().with_autopilot(autopilot)
    for name, changes in sections.items():
        cfg = dataclasses.replace(cfg, **{name: dataclasses.replace(getattr(cfg, name), **changes)})
    return cfg


def sim(autopilot="px4", **sections) -> SimVehicle:
    return SimVehicle(config(autopilot, **sections))


class Log:
    """Everything a vehicle sent, with the simulation time [s] it was sent at."""

    def __init__(self, veh):
        self.veh, self.items = veh, []

    def run(self, seconds, setpoint=None, step_ms=10):
        """Advance in lockstep-like steps, streaming telemetry (and a setpoint, if given)."""
        veh = self.veh
        for _ in range(int(round(seconds * 1000 / step_ms))):
            if setpoint is not None:
                veh.handle(wire(setpoint), "api")
            veh.advance(step_ms)
            veh.telemetry()
            self.take()
        return self

    def send(self, msg):
        self.veh.handle(msg, "api")
        return self.take()

    def take(self):
        new = [(self.veh.now, m) for _, m in self.veh.drain()]
        self.items += new
        return [m for _, m in new]

    def of(self, kind):
        return [(t, m) for t, m in self.items if m.get_type() == kind]

    def texts(self):
        """STATUSTEXTs, MAVLink 2 chunks joined."""
        return texts([(None, m) for _, m in self.items])


def ack(msgs):
    return next(m for m in msgs if m.get_type() == "COMMAND_ACK")


def set_mode(number):
    return cmd(176, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number)


def arducopter_up(veh, alt=4.0):
    """GUIDED, arm, NAV_TAKEOFF to `alt` above home, and settle there."""
    log = Log(veh).run(0.5)
    assert ack(log.send(set_mode(GUIDED))).result == ACCEPTED
    assert ack(log.send(cmd(400, 1))).result == ACCEPTED
    assert ack(log.send(cmd(22, 0, 0, 0, 0, 0, 0, alt))).result == ACCEPTED
    log.run(alt / 2.5 + 4.0)
    assert veh.physics.x[2] == pytest.approx(alt, abs=0.15) and veh.ap.mode is Mode.GUIDED
    return log


def px4_up(veh):
    log = Log(veh).run(0.5)
    assert ack(log.send(cmd(400, 1))).result == ACCEPTED
    assert ack(log.send(cmd(22, 0, 0, 0, 0, 0, 0, NAN))).result == ACCEPTED
    log.run(6.0)
    assert veh.ap.mode is Mode.HOLD and veh.physics.x[2] == pytest.approx(2.5, abs=0.15)
    return log


def vz_after(log, seconds):
    """Vertical speed (up) [m/s] after flying `seconds` more."""
    log.run(seconds)
    return log.veh.physics.x[5]


# --------------------------------------------------------------------------- ArduCopter modes

def test_loiter_without_rc_descends_at_the_pilots_minimum_throttle_rate():
    # PILOT_SPEED_DN = 0 means PILOT_SPEED_UP (250 cm/s): what ArduCopter SITL did from 4 m
    veh = sim("ardupilot", ardupilot=dict(rc_throttle=0.0))
    log = arducopter_up(veh)
    assert ack(log.send(set_mode(LOITER))).result == ACCEPTED
    assert vz_after(log, 1.0) == pytest.approx(-2.5, abs=0.15)
    x0 = veh.physics.x
    assert math.hypot(x0[0], x0[1]) < 0.2  # the horizontal hold stays
    log.run(3.0)
    assert veh.physics.landed or veh.physics.crash is not None  # 2.5 m/s exceeds the crash limit


def test_loiter_descent_follows_pilot_speed_dn_and_lands_on_its_own():
    veh = sim("ardupilot", ardupilot=dict(rc_throttle=0.0, pilot_speed_dn_cm_s=100.0, disarm_delay_s=2.0))
    log = arducopter_up(veh)
    log.send(set_mode(LOITER))
    assert vz_after(log, 1.5) == pytest.approx(-1.0, abs=0.1)
    log.run(5.0)
    assert veh.physics.landed and veh.physics.crash is None
    log.run(2.5)  # DISARM_DELAY on the ground with the throttle at minimum
    assert not veh.ap.armed and veh.ap.mode is Mode.HOLD
    assert any("auto-disarmed" in t for t in log.texts()), log.texts()


def test_loiter_holds_with_the_throttle_centred_and_climbs_above_the_dead_band():
    veh = sim("ardupilot")  # default: rc_throttle 0.5, as today
    log = arducopter_up(veh)
    log.send(set_mode(LOITER))
    log.run(3.0)
    assert veh.physics.x[2] == pytest.approx(4.0, abs=0.1) and abs(veh.physics.x[5]) < 0.05
    up = sim("ardupilot", ardupilot=dict(rc_throttle=1.0))
    log = arducopter_up(up)
    log.send(set_mode(LOITER))
    assert vz_after(log, 3.0) == pytest.approx(2.5, abs=0.15)  # full stick: PILOT_SPEED_UP


def test_alt_hold_levels_and_takes_the_climb_rate_from_the_throttle():
    veh = sim("ardupilot", ardupilot=dict(rc_throttle=0.0, pilot_speed_dn_cm_s=150.0))
    log = arducopter_up(veh)
    assert ack(log.send(set_mode(ALT_HOLD))).result == ACCEPTED
    assert veh.ap.custom_mode == ALT_HOLD
    assert vz_after(log, 1.5) == pytest.approx(-1.5, abs=0.15)
    x = veh.physics.x
    assert abs(x[6]) < 0.05 and abs(x[7]) < 0.05  # level
    hold = sim("ardupilot")
    log = arducopter_up(hold)
    log.send(set_mode(ALT_HOLD))
    log.run(3.0)
    assert hold.physics.x[2] == pytest.approx(4.0, abs=0.15)


@pytest.mark.parametrize("mode", [BRAKE, GUIDED])
def test_brake_and_guided_hold_position_and_altitude_without_rc(mode):
    veh = sim("ardupilot", ardupilot=dict(rc_throttle=0.0))
    log = arducopter_up(veh)
    if mode == GUIDED:  # a position target where it is
        log.send(wire(mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b110111111000, 0.0, 0.0, -4.0, 0, 0, 0, 0, 0, 0, 0, 0)))
    else:
        assert ack(log.send(set_mode(BRAKE))).result == ACCEPTED
        assert veh.ap.custom_mode == BRAKE
    log.run(5.0)
    x = veh.physics.x
    assert x[2] == pytest.approx(4.0, abs=0.1) and math.hypot(x[0], x[1]) < 0.1


# --------------------------------------------------------------------------- ArduCopter LAND

def test_land_is_faster_above_land_alt_low_then_land_speed_and_disarms_itself():
    veh = sim("ardupilot")
    log = arducopter_up(veh, alt=18.0)
    assert ack(log.send(set_mode(LAND))).result == ACCEPTED
    t_land = veh.now
    assert vz_after(log, 2.5) == pytest.approx(-1.5, abs=0.1)  # LAND_SPEED_HIGH 0: WPNAV_SPEED_DN
    while veh.physics.x[2] > 1.0:
        log.run(0.1)
    assert veh.physics.x[5] == pytest.approx(-0.5, abs=0.05)  # LAND_SPEED below LAND_ALT_LOW
    log.run(5.0)
    assert veh.physics.landed and not veh.ap.armed and veh.ap.mode is Mode.LAND
    touch = next(t for t, m in log.of("EXTENDED_SYS_STATE")
                 if m.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND and t > t_land)
    disarmed = next(t for t, m in log.of("HEARTBEAT") if not m.base_mode & ARMED and t > touch)
    assert 0.9 <= disarmed - touch <= 2.1  # the land detector's second, then the next heartbeat


def test_a_disarm_before_the_land_detector_is_sure_fails_as_arducopter():
    veh = sim("ardupilot", ardupilot=dict(disarm_needs_land_complete=True))
    log = arducopter_up(veh, alt=2.0)
    log.send(set_mode(LAND))
    log.run(1.0)
    a = ack(log.send(cmd(400, 0)))
    assert a.result == FAILED and veh.ap.armed and "not landed" in log.texts()[-1]
    while not veh.physics.landed:
        log.run(0.01)
    a = ack(log.send(cmd(400, 0)))  # on the ground, but not for a second yet
    assert a.result == FAILED and veh.ap.armed and "land detector" in log.texts()[-1]
    log.run(1.2)  # LAND disarms by itself; a disarm now is an accepted no-op
    assert not veh.ap.armed and ack(log.send(cmd(400, 0))).result == ACCEPTED


def test_without_the_land_complete_rule_a_disarm_on_touchdown_is_accepted():
    veh = sim("ardupilot")  # default: the rule off, as before
    log = arducopter_up(veh, alt=2.0)
    log.send(set_mode(LAND))
    while not veh.physics.landed:
        log.run(0.01)
    assert ack(log.send(cmd(400, 0))).result == ACCEPTED and not veh.ap.armed


# --------------------------------------------------------------------------- landed state

@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_extended_sys_state_walks_through_the_landed_states_and_heartbeat_follows_disarm(autopilot):
    veh = sim(autopilot)
    log = arducopter_up(veh, alt=2.5) if autopilot == "ardupilot" else px4_up(veh)
    log.send(set_mode(LAND) if autopilot == "ardupilot" else cmd(21))
    log.run(8.0)
    states = [m.landed_state for _, m in log.of("EXTENDED_SYS_STATE")]
    seen = [s for i, s in enumerate(states) if i == 0 or s != states[i - 1]]
    S = mavlink
    # PX4's AUTO.TAKEOFF and ArduCopter's GUIDED takeoff both show TAKEOFF
    assert seen == [S.MAV_LANDED_STATE_ON_GROUND, S.MAV_LANDED_STATE_TAKEOFF, S.MAV_LANDED_STATE_IN_AIR,
                    S.MAV_LANDED_STATE_LANDING, S.MAV_LANDED_STATE_ON_GROUND]
    hbs = [bool(m.base_mode & ARMED) for _, m in log.of("HEARTBEAT")]
    assert hbs[-1] is False and True in hbs and not veh.ap.armed


# --------------------------------------------------------------------------- PX4 Hold and Land

def test_px4_hold_holds_and_land_descends_at_mpc_land_speed_then_disarms_after_com_disarm_land():
    veh = sim("px4")
    log = px4_up(veh)
    log.run(3.0)
    assert veh.physics.x[2] == pytest.approx(2.5, abs=0.1)  # Hold: altitude and position
    log.send(cmd(21))
    assert vz_after(log, 2.0) == pytest.approx(-0.7, abs=0.05)  # MPC_LAND_SPEED
    while not veh.physics.landed:
        log.run(0.01)
    touch = veh.now
    log.run(1.5)
    assert veh.ap.armed  # COM_DISARM_LAND = 2 s
    log.run(1.0)
    assert not veh.ap.armed
    assert any("Landing detected: auto-disarmed" in t for t in log.texts())
    assert 2.0 <= veh.now - touch


def test_px4_land_descends_at_mpc_z_vel_max_dn_above_mpc_land_alt1_and_slows_below_alt2():
    veh = sim("px4")
    log = Log(veh).run(0.5)
    log.send(cmd(400, 1))
    log.send(cmd(22, 0, 0, 0, 0, 0, 0, veh.cfg.home.alt_m + 14.0))  # param7: AMSL
    log.run(14.0)
    assert veh.physics.x[2] == pytest.approx(14.0, abs=0.15)
    log.send(cmd(21))
    assert vz_after(log, 2.0) == pytest.approx(-1.5, abs=0.1)  # MPC_Z_VEL_MAX_DN above 10 m
    while veh.physics.x[2] > 7.5:
        log.run(0.05)
    assert -1.5 + 0.1 < veh.physics.x[5] < -0.7 - 0.1  # in between: slowing
    while veh.physics.x[2] > 3.0:
        log.run(0.05)
    assert veh.physics.x[5] == pytest.approx(-0.7, abs=0.05)  # MPC_LAND_SPEED below 5 m


# --------------------------------------------------------------------------- estimator

@pytest.mark.parametrize("autopilot, prefix", [("px4", "Preflight Fail: "), ("ardupilot", "PreArm: ")])
def test_no_position_until_the_estimator_is_ready_and_arming_refused(autopilot, prefix):
    veh = sim(autopilot, estimator=dict(ready_delay_s=30.0, prearm_text_interval_s=10.0))
    log = Log(veh)
    if autopilot == "ardupilot":
        a = ack(log.send(set_mode(GUIDED)))
        assert a.result == FAILED and "requires position" in log.texts()[-1]
    log.run(25.0, step_ms=20)
    assert not log.of("LOCAL_POSITION_NED") and not log.of("GLOBAL_POSITION_INT") and not log.of("HOME_POSITION")
    a = ack(log.send(cmd(400, 1)))
    assert a.result != ACCEPTED and not veh.ap.armed and prefix in log.texts()[-1]
    said = [(t, x) for t, m in log.of("STATUSTEXT") for x in [m.text] if x.startswith(prefix)]
    assert [round(t) for t, _ in said[:3]] == [0, 10, 20]  # at boot, then every interval
    fixes = [(m.fix_type, m.satellites_visible) for _, m in log.of("GPS_RAW_INT")]
    assert fixes[0][0] == mavlink.GPS_FIX_TYPE_NO_FIX and fixes[-1][0] == mavlink.GPS_FIX_TYPE_3D_FIX
    assert [f for f, _ in fixes] == sorted(f for f, _ in fixes)  # the fix only improves
    assert fixes[-1][1] > fixes[0][1]
    health = [m.onboard_control_sensors_health for _, m in log.of("SYS_STATUS")]
    assert not health[-1] & mavlink.MAV_SYS_STATUS_SENSOR_GPS
    log.run(6.0, step_ms=20)
    assert log.of("LOCAL_POSITION_NED") and log.of("HOME_POSITION")
    assert log.of("GPS_RAW_INT")[-1][1].satellites_visible == 12
    assert log.of("SYS_STATUS")[-1][1].onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_GPS
    if autopilot == "ardupilot":
        assert ack(log.send(set_mode(GUIDED))).result == ACCEPTED
    assert ack(log.send(cmd(400, 1))).result == ACCEPTED and veh.ap.armed


def test_ardupilot_sends_ekf_status_report_not_ready_then_ready():
    veh = sim("ardupilot", estimator=dict(ready_delay_s=5.0))
    log = Log(veh).run(8.0, step_ms=20)
    reports = [(t, m) for t, m in log.of("EKF_STATUS_REPORT")]
    assert 7 <= len(reports) <= 9  # 1 Hz
    pos = apm.EKF_POS_HORIZ_ABS
    assert all(not m.flags & pos for t, m in reports if t < 5.0)
    assert all(m.flags & pos and m.flags & apm.EKF_PRED_POS_HORIZ_ABS for t, m in reports if t >= 5.0)
    assert "Position estimate ready" in log.texts()
    codec = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    assert apm.MAVLink(None).parse_buffer(reports[0][1].pack(codec))[0].get_type() == "EKF_STATUS_REPORT"


def test_px4_sends_no_ekf_status_report_and_none_without_a_delay():
    for veh in (sim("px4", estimator=dict(ready_delay_s=3.0)), sim("ardupilot")):
        log = Log(veh).run(4.0, step_ms=20)
        assert not log.of("EKF_STATUS_REPORT")


def test_local_origin_above_the_takeoff_point():
    veh = sim("px4", estimator=dict(origin_height_m=1.5))
    log = Log(veh).run(1.0)
    lp = log.of("LOCAL_POSITION_NED")[-1][1]
    assert lp.z == pytest.approx(1.5, abs=1e-6)  # on the ground, 1.5 m below the origin
    home = log.of("HOME_POSITION")[-1][1]
    assert home.z == pytest.approx(1.5) and home.altitude == round(veh.cfg.home.alt_m * 1000)
    gp = log.of("GLOBAL_POSITION_INT")[-1][1]
    assert gp.relative_alt == 0  # relative to home, the real take-off point
    # a position setpoint is in the same local frame: z = -2 is 2 m above the origin, 3.5 m up
    log.send(cmd(400, 1))
    sp = mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b110111111000, 0.0, 0.0, -2.0, 0, 0, 0, 0, 0, 0, 0, 0)
    log.run(0.3, setpoint=sp)
    assert ack(log.send(cmd(176, 1, 6))).result == ACCEPTED  # OFFBOARD
    log.run(6.0, setpoint=sp)
    assert veh.physics.x[2] == pytest.approx(3.5, abs=0.1)
    assert log.of("LOCAL_POSITION_NED")[-1][1].z == pytest.approx(-2.0, abs=0.1)


# --------------------------------------------------------------------------- version

@pytest.mark.parametrize("autopilot, version, word", [("px4", "1.15.4", 0x010F04FF), ("px4", "1.13.3", 0x010D03FF),
                                                      ("ardupilot", "4.7.0", 0x040700FF)])
def test_autopilot_version_is_encoded_as_the_autopilot_does(autopilot, version, word):
    key = "px4_version" if autopilot == "px4" else "ardupilot_version"
    veh = sim(autopilot, identity={key: version})
    for request in (cmd(512, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION), cmd(520, 1)):
        out = Log(veh).send(request)
        assert ack(out).result == ACCEPTED
        av = next(m for m in out if m.get_type() == "AUTOPILOT_VERSION")
        assert av.flight_sw_version == word


def test_px4_from_1_14_rejects_torque_setpoints_older_ones_take_them():
    torque = mavlink.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [0.0, 0.0, 0.0, 0.3] + [0.0] * 4)
    new = sim("px4", identity=dict(px4_version="1.15.4"))
    log = Log(new)
    for _ in range(3):
        log.send(wire(torque))
    assert new.ap.stats.setpoints_rejected == 3 and new.ap.stats.setpoints_accepted == 0
    said = [t for t in log.texts() if "SET_ACTUATOR_CONTROL_TARGET" in t]
    assert len(said) == 1 and "PX4 1.15.4" in said[0]  # once
    old = sim("px4", identity=dict(px4_version="1.13.3"))
    Log(old).send(wire(torque))
    assert old.ap.stats.setpoints_accepted == 1


# --------------------------------------------------------------------------- reboot, brown-out

def test_reboot_is_silent_for_the_outage_then_the_clock_restarts():
    veh = sim("px4", reboot=dict(outage_s=1.0))
    log = Log(veh).run(3.0)
    a = ack(log.send(cmd(246, 1)))
    assert a.result == ACCEPTED
    t0 = veh.steps
    quiet = Log(veh)
    quiet.run(0.9)
    assert not quiet.items and veh.down
    assert quiet.send(cmd(400, 1)) == []  # deaf while rebooting
    quiet.run(0.2)
    assert not veh.down and veh.boots == 1
    hb = quiet.of("HEARTBEAT")
    assert hb and hb[0][0] < 0.2  # the clock restarted with the boot
    t_ms = [m.time_boot_ms for _, m in quiet.of("ATTITUDE")]
    assert t_ms[0] < 200 and veh.steps - t0 < 1200


def test_reboot_is_refused_while_armed():
    veh = sim("px4")
    log = px4_up(veh)
    assert ack(log.send(cmd(246, 1))).result == TEMP_REJECTED and not veh.down


def test_a_brownout_in_flight_restarts_the_clock_and_the_vehicle_falls():
    veh = sim("px4", reboot=dict(outage_s=0.5))
    log = px4_up(veh)
    t_before = log.of("ATTITUDE")[-1][1].time_boot_ms
    assert t_before > 5000
    veh.brownout()
    log.run(1.0)
    assert veh.boots == 1 and not veh.ap.armed and veh.ap.mode is Mode.HOLD
    t_after = [m.time_boot_ms for _, m in log.of("ATTITUDE")][-1]
    assert t_after < 600  # time_boot_ms went backwards
    assert veh.physics.x[2] < 2.0  # motors off since the brown-out


def test_brownout_at_from_sim_toml_fires_once():
    veh = sim("px4", reboot=dict(brownout_at_s=2.0))
    Log(veh).run(3.0)
    assert veh.boots == 1 and veh.now == pytest.approx(1.0, abs=0.02)
    Log(veh).run(3.0)
    assert veh.boots == 1


# --------------------------------------------------------------------------- settings

@pytest.mark.parametrize("table, line, words", [
    ("estimator", "ready_delay_s = -1.0", "ready_delay_s must be in [0, 600]"),
    ("estimator", "ready_delay = 5.0", "unknown key"),
    ("reboot", "outage_s = 100.0", "outage_s must be in [0, 60]"),
    ("identity", 'px4_version = "1.15"', 'major.minor.patch'),
    ("ardupilot", "rc_throttle = 1.5", "rc_throttle must be in [0, 1]"),
    ("ardupilot", "land_alt_low_cm = 50.0", "LAND_ALT_LOW"),
    ("flight", "land_alt1_m = 500.0", "MPC_LAND_ALT1"),
])
def test_new_settings_are_validated_naming_file_line_and_key(tmp_path, table, line, words):
    from quadlink.base.config import CONFIG_DIR, ConfigError
    path = tmp_path / "sim.toml"
    path.write_text(f'vehicle_file = "{(CONFIG_DIR / "vehicle.toml").as_posix()}"\n\n[{table}]\n{line}\n')
    with pytest.raises(ConfigError) as e:
        load_sim_config(path)
    key = line.split(" =")[0]
    assert f"{path}:4" in str(e.value) and key in str(e.value) and words in str(e.value), str(e.value)
