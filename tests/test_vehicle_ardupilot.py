"""The bundled vehicle as ArduCopter (`quadlink sim --autopilot ardupilot`).

Sans-I/O first (fake messages, a fake clock): identity, Copter mode numbers, arming and its
refusals, takeoff rules, setpoints accepted in GUIDED/GUIDED_NOGPS only, what
SET_ATTITUDE_TARGET's thrust means (a climb rate unless GUID_OPTIONS bit 3) and GUID_TIMEOUT.
Then the physics without a network (SimVehicle), then real links on 127.0.0.1: UDP in
lockstep, and MAVLink over TCP to pymavlink's `mavutil` as to ArduPilot SITL on 5760.
"""
import math
import os
import socket
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from sim_bridge import inner  # noqa: E402
from sim_bridge.autopilot import Autopilot, Event, IllegalTransition, Mode, VehicleState  # noqa: E402
from sim_bridge.personality import ARDUPILOT, PX4  # noqa: E402
from sim_bridge.server import SimVehicle  # noqa: E402
from sim_bridge.vehicle_config import load_sim_config  # noqa: E402
from test_vehicle_autopilot import acks, cmd, texts, wire  # noqa: E402
from test_vehicle_udp import Client  # noqa: E402

STABILIZE, GUIDED, LOITER, RTL, LAND, GUIDED_NOGPS = 0, 4, 5, 6, 9, 20
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
FAILED, ACCEPTED, DENIED = mavlink.MAV_RESULT_FAILED, mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED
NAN = float("nan")
IN_AIR = VehicleState(0.0, (0.0, 0.0, 3.0) + (0.0,) * 9, landed=False)


def ap_cfg():
    return load_sim_config().with_autopilot("ardupilot")


HOVER = (lambda v: v.mass_kg * v.g_m_s2 / v.thrust_max_n)(ap_cfg().vehicle)


def rates(p=0.0, q=0.0, r=0.0, thrust=0.5):
    return mavlink.MAVLink_set_attitude_target_message(
        0, 1, 1, mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE, [1, 0, 0, 0], p, q, r, thrust)


def attitude(q, thrust=0.5):
    return mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 7, list(q), 0, 0, 0, thrust)


def set_mode(number):
    return cmd(176, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number)


def param_set(name, value):
    return wire(mavlink.MAVLink_param_set_message(1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32))


# Lockstep clock while no GUIDED setpoint may be sent (GUIDED's takeoff would give way to it):
# ArduPilot has no SET_ACTUATOR_CONTROL_TARGET, so it is rejected, but it still advances time.
CLOCK = mavlink.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [0.0] * 8)


class Bench:
    """An ArduPilot-personality autopilot, a vehicle state we choose, a clock we move."""

    def __init__(self, **state):
        self.cfg = ap_cfg()
        self.ap = Autopilot(self.cfg)
        self.now = 0.0
        self.state = VehicleState.at_rest(**state)

    def send(self, msg, link="api"):
        if msg.get_srcSystem() == 0:  # not through a codec yet
            msg = wire(msg)
        self.ap.handle(msg, link, self.now, self.state)
        return self.ap.drain()

    def tick_until(self, t_end, dt=0.004):
        demand = None
        while self.now < t_end - 1e-9:
            self.now += dt
            demand = self.ap.tick(self.now, self.state)
        return demand, self.ap.drain()


def _guided_in_air(b):
    assert acks(b.send(set_mode(GUIDED)))[0].result == ACCEPTED
    assert acks(b.send(cmd(400, 1)))[0].result == ACCEPTED
    b.state = IN_AIR


# --------------------------------------------------------------------------- identity and modes

def test_heartbeat_is_arducopter_quadrotor_in_stabilize_and_mavutil_names_its_modes():
    from pymavlink import mavutil
    b = Bench()
    assert b.ap.mode is Mode.STABILIZE and b.ap.custom_mode == STABILIZE  # Copter boots in STABILIZE
    hb = b.ap._encode("HEARTBEAT", 0.0, None)
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.type == mavlink.MAV_TYPE_QUADROTOR
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and not hb.base_mode & ARMED
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_AUTO_ENABLED  # ArduPilot never sets it
    for number, name in ((GUIDED, "GUIDED"), (LOITER, "LOITER"), (GUIDED_NOGPS, "GUIDED_NOGPS"),
                         (LAND, "LAND"), (STABILIZE, "STABILIZE")):
        assert acks(b.send(set_mode(number)))[0].result == ACCEPTED, (name, texts(b.ap.drain()))
        hb = wire(b.ap._encode("HEARTBEAT", 0.0, None), src=(1, 1))
        assert hb.custom_mode == number
        assert mavutil.mode_string_v10(hb) == name  # what MAVProxy and mavutil show
    av = b.ap._encode("AUTOPILOT_VERSION", 0.0, None)
    assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2


def test_set_mode_message_is_acknowledged_as_command_11_like_ardupilot():
    b = Bench()
    out = b.send(mavlink.MAVLink_set_mode_message(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED))
    assert [(a.command, a.result) for a in acks(out)] == [(mavlink.MAVLINK_MSG_ID_SET_MODE, ACCEPTED)]
    assert b.ap.mode is Mode.GUIDED


@pytest.mark.parametrize("number, result, words", [
    (8, FAILED, "No such mode 8"),
    (16, FAILED, "Mode change to POSHOLD failed: not implemented"),
    (3, FAILED, "Mode change to AUTO failed: not implemented"),
])
def test_unknown_and_unimplemented_modes_fail_with_a_reason(number, result, words):
    b = Bench()
    out = b.send(set_mode(number))
    assert acks(out)[0].result == result
    assert any(words in t for t in texts(out)), texts(out)
    assert b.ap.mode is Mode.STABILIZE


def test_mode_without_custom_flag_is_denied_and_stabilize_in_flight_fails():
    b = Bench()
    out = b.send(cmd(176, 0, GUIDED))
    assert acks(out)[0].result == DENIED and "CUSTOM_MODE_ENABLED" in texts(out)[0]
    _guided_in_air(b)
    out = b.send(set_mode(STABILIZE))
    assert acks(out)[0].result == FAILED
    assert any(t.startswith("Mode change to STABILIZE failed: no RC input") for t in texts(out)), texts(out)
    assert b.ap.mode is Mode.GUIDED


def test_the_transition_table_is_arducopters():
    t = ARDUPILOT.transitions
    assert (Mode.LAND, Event.ARM) not in t and (Mode.RTL, Event.ARM) not in t  # allows_arming() false
    assert (Mode.GUIDED, Event.ARM) in t and (Mode.STABILIZE, Event.ARM) in t
    assert [m for m in ARDUPILOT.modes if (m, Event.REQUEST_TAKEOFF) in t] == [Mode.GUIDED]
    assert t[(Mode.LAND, Event.DISARM)] is Mode.LAND  # ArduPilot keeps its mode when disarming
    assert Mode.OFFBOARD not in ARDUPILOT.modes and Mode.GUIDED not in PX4.modes
    b = Bench()
    with pytest.raises(IllegalTransition):
        b.ap.fire(Event.REQUEST_OFFBOARD)
    # every internal mode shows a Copter number, and the takeoff shows as GUIDED
    assert {ARDUPILOT.custom_mode(m) for m in ARDUPILOT.modes} == {0, 2, 4, 5, 6, 9, 17, 20}
    assert (Mode.ALT_HOLD, Event.ARM) in t and (Mode.BRAKE, Event.ARM) not in t
    assert ARDUPILOT.mode_name(Mode.TAKEOFF) == "GUIDED" and ARDUPILOT.mode_name(Mode.HOLD) == "LOITER"


# --------------------------------------------------------------------------- arming

def test_arming_refusals_say_why_the_ardupilot_way_and_2989_forces():
    b = Bench()
    b.state = VehicleState(0.0, (0.0,) * 6 + (0.7, 0.0, 0.0) + (0.0,) * 3)  # 40 deg roll
    out = b.send(cmd(400, 1))
    assert acks(out)[0].result == FAILED
    assert "Arm: Leaning 40 deg (ANGLE_MAX 30 deg)" in texts(out), texts(out)
    assert b.ap.arming_refusal(0.0) is not None  # SYS_STATUS clears PREARM_CHECK too
    out = b.send(cmd(400, 1, 2989))  # magic_force_arm_value
    assert acks(out)[0].result == ACCEPTED and b.ap.armed
    b.send(cmd(400, 0))
    b.send(set_mode(LAND))
    out = b.send(cmd(400, 1, 2989))  # forcing does not make LAND armable
    assert acks(out)[0].result == FAILED and "Arm: LAND mode not armable" in texts(out), texts(out)


def test_disarm_in_flight_needs_21196_not_2989():
    b = Bench()
    _guided_in_air(b)
    for force in (0, 2989):
        out = b.send(cmd(400, 0, force))
        assert acks(out)[0].result == FAILED and b.ap.armed
        assert any("not landed (param2=21196 forces it)" in t for t in texts(out)), texts(out)
    out = b.send(cmd(400, 0, 21196))
    assert acks(out)[0].result == ACCEPTED and not b.ap.armed
    assert b.ap.mode is Mode.GUIDED


def test_auto_disarm_after_disarm_delay_without_takeoff():
    b = Bench()
    b.send(set_mode(GUIDED))
    b.send(cmd(400, 1))
    delay = b.ap.params["DISARM_DELAY"]
    b.tick_until(delay - 0.01)
    assert b.ap.armed
    _, out = b.tick_until(delay + 0.01)
    assert not b.ap.armed and any("no takeoff within 10 s" in t for t in texts(out)), texts(out)


# --------------------------------------------------------------------------- takeoff

@pytest.mark.parametrize("setup, words", [
    ((), "not armed"),
    (("loiter",), "LOITER has no user takeoff (use GUIDED)"),
    (("guided", "flying"), "already flying"),
])
def test_takeoff_only_armed_on_the_ground_in_guided(setup, words):
    b = Bench()
    if "loiter" in setup:
        b.send(set_mode(LOITER))
        b.send(cmd(400, 1))
    if "guided" in setup:
        b.send(set_mode(GUIDED))
        b.send(cmd(400, 1))
    if "flying" in setup:
        b.state = IN_AIR
    out = b.send(cmd(22, 0, 0, 0, 0, 0, 0, 2.0))
    assert acks(out)[0].result == FAILED
    assert any(t.startswith("Takeoff failed") and words in t for t in texts(out)), texts(out)


def test_takeoff_param7_is_above_home_and_climbs_at_wpnav_speed_up_in_guided():
    b = Bench()
    b.send(set_mode(GUIDED))
    b.send(cmd(400, 1))
    out = b.send(cmd(22, 0, 0, 0, 0, 0, 0, 3.0))  # 3 m above home (PX4 would read AMSL)
    assert acks(out)[0].result == ACCEPTED
    assert b.ap.mode is Mode.TAKEOFF and b.ap.custom_mode == GUIDED
    d = b.ap.tick(0.004, b.state)
    assert d.pos_nwu_m[2] == 3.0 and d.vel_up_max_m_s == pytest.approx(2.5)  # WPNAV_SPEED_UP 250 cm/s
    # a GUIDED setpoint during the takeoff takes over (ArduPilot: the guided submode changes)
    b.send(rates(thrust=0.6))
    assert b.ap.mode is Mode.GUIDED and isinstance(b.ap.tick(0.008, b.state), inner.RateDemand)


# --------------------------------------------------------------------------- setpoints

def test_rate_setpoints_outside_guided_are_rejected_with_a_reason():
    b = Bench()
    for number, name in ((STABILIZE, "STABILIZE"), (LOITER, "LOITER")):
        b.send(set_mode(number))
        b.now += 1.1  # past the rate limit of rejection texts
        out = b.send(rates())
        assert any(f"SET_ATTITUDE_TARGET ignored in {name}: ArduCopter accepts it in GUIDED and "
                   f"GUIDED_NOGPS only" in t for t in texts(out)), texts(out)
    b.send(set_mode(GUIDED_NOGPS))
    b.now += 1.1
    out = b.send(mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b110111111000, 0, 0, -2, 0, 0, 0, 0, 0, 0, 0, 0))
    assert any("ignored in GUIDED_NOGPS: ArduCopter accepts it in GUIDED only" in t for t in texts(out)), texts(out)
    b.now += 1.1
    out = b.send(CLOCK)
    assert any("SET_ACTUATOR_CONTROL_TARGET is not an input of ArduCopter" in t for t in texts(out)), texts(out)
    assert b.ap.stats.setpoints_rejected == 4 and b.ap.stats.setpoints_accepted == 0
    b.send(rates())
    assert b.ap.stats.setpoints_accepted == 1  # GUIDED_NOGPS takes SET_ATTITUDE_TARGET


def test_thrust_field_is_a_climb_rate_unless_guid_options_bit_3():
    """GCS_Mavlink.cpp: thrust 0.5 holds the altitude, 1 climbs at WPNAV_SPEED_UP, 0 descends at
    WPNAV_SPEED_DN, linearly in between; GUID_OPTIONS bit 3 (8) makes it normalized thrust."""
    p = dict(GUID_OPTIONS=0.0, WPNAV_SPEED_UP=250.0, WPNAV_SPEED_DN=150.0)
    meaning = ARDUPILOT.thrust_meaning
    for thrust, climb in ((0.5, 0.0), (1.0, 2.5), (0.0, -1.5), (0.75, 1.25), (0.25, -0.75)):
        t, c = meaning(thrust, p)
        assert math.isnan(t) and c == pytest.approx(climb), thrust
    for options in (8.0, 8.0 + 1 + 4, 255.0):
        t, c = meaning(0.3, {**p, "GUID_OPTIONS": options})
        assert t == 0.3 and math.isnan(c)
    assert math.isnan(meaning(0.3, {**p, "GUID_OPTIONS": 7.0})[0])  # other bits: still a climb rate
    assert PX4.thrust_meaning(0.3, {})[0] == 0.3  # PX4: always thrust
    # through the autopilot, rates and attitude alike, following PARAM_SET at run time
    b = Bench()
    _guided_in_air(b)
    b.send(rates(0.1, 0.0, 0.0, thrust=0.8))
    d = b.ap._offboard_demand
    assert isinstance(d, inner.RateDemand) and math.isnan(d.thrust_norm) and d.climb_up_m_s == pytest.approx(1.5)
    out = b.send(param_set("GUID_OPTIONS", 8.0))
    assert out[-1][1].param_value == 8.0
    b.send(attitude((1, 0, 0, 0), thrust=HOVER))
    d = b.ap._offboard_demand
    assert isinstance(d, inner.AttitudeDemand) and d.thrust_norm == pytest.approx(HOVER) and math.isnan(d.climb_up_m_s)
    out = b.send(param_set("GUID_OPTIONS", 8.5))
    assert "must be a whole number" in texts(out)[0] and b.ap.params["GUID_OPTIONS"] == 8.0


def test_guid_timeout_levels_the_vehicle_with_zero_climb_rate_and_stays_guided():
    b = Bench()
    _guided_in_air(b)
    b.send(param_set("GUID_OPTIONS", 8.0))
    b.state = VehicleState(0.0, (0.0, 0.0, 3.0) + (0.0, 0.0, 0.0) + (0.0, 0.0, 1.2) + (0.0,) * 3, landed=False)
    tilted = (math.cos(0.1), math.sin(0.1), 0.0, 0.0)
    b.send(attitude(tilted, thrust=0.3))
    t_sp = b.now
    timeout = b.ap.params["GUID_TIMEOUT"]
    assert timeout == 3.0
    d, _ = b.tick_until(t_sp + timeout - 0.01)
    assert isinstance(d, inner.AttitudeDemand) and d.thrust_norm == pytest.approx(0.3)
    d, out = b.tick_until(t_sp + timeout + 0.01)
    assert b.ap.mode is Mode.GUIDED and b.ap.armed  # no mode change, no failsafe
    assert isinstance(d, inner.AttitudeDemand) and d.climb_up_m_s == 0.0 and math.isnan(d.thrust_norm)
    from quadlink.base.frames import quat_to_euler
    assert quat_to_euler(d.q_nwu) == pytest.approx((0.0, 0.0, 1.2))  # level, keeping the yaw
    assert any("GUID_TIMEOUT" in t and "levelling, holding altitude" in t for t in texts(out)), texts(out)
    b.send(rates(thrust=0.4))  # a new setpoint resumes tracking
    d, _ = b.tick_until(b.now + 0.01)
    assert isinstance(d, inner.RateDemand) and d.thrust_norm == pytest.approx(0.4)
    # GUID_TIMEOUT is a parameter: 1 s now
    b.send(param_set("GUID_TIMEOUT", 1.0))
    b.send(rates(thrust=0.4))
    t_sp = b.now
    d, _ = b.tick_until(t_sp + 0.99)
    assert isinstance(d, inner.RateDemand)
    d, _ = b.tick_until(t_sp + 1.01)
    assert isinstance(d, inner.AttitudeDemand) and d.climb_up_m_s == 0.0


def test_guided_nogps_starts_level_with_zero_climb_and_idles_on_the_ground():
    b = Bench()
    b.send(set_mode(GUIDED_NOGPS))
    b.send(cmd(400, 1))
    d, _ = b.tick_until(0.01)
    assert isinstance(d, inner.IdleDemand)  # landed, no positive climb: ground idle
    b.send(rates(thrust=0.7))  # a climb rate above zero spools up
    d, _ = b.tick_until(0.02)
    assert isinstance(d, inner.RateDemand) and d.climb_up_m_s > 0
    b.state = IN_AIR
    b.send(set_mode(GUIDED))
    b.send(set_mode(GUIDED_NOGPS))
    d, _ = b.tick_until(0.03)
    assert isinstance(d, inner.AttitudeDemand) and d.climb_up_m_s == 0.0


def test_parameters_are_served_under_ardupilot_names_and_units():
    b = Bench()
    out = b.send(mavlink.MAVLink_param_request_list_message(1, 1))
    values = {m.param_id: m.param_value for _, m in out}
    assert len(values) == out[0][1].param_count == len(ARDUPILOT.param_defs)
    v = b.cfg.vehicle
    assert values["MOT_THST_HOVER"] == pytest.approx(v.mass_kg * v.g_m_s2 / v.thrust_max_n, rel=1e-6)
    assert (values["GUID_OPTIONS"], values["GUID_TIMEOUT"]) == (0.0, 3.0)
    assert (values["WPNAV_SPEED_UP"], values["WPNAV_SPEED_DN"], values["LAND_SPEED"]) == (250.0, 150.0, 50.0)
    assert values["QL_MASS_KG"] == pytest.approx(v.mass_kg) and values["QL_LOCKSTEP_HZ"] == 100.0
    px4_only = [n for n in values if n.startswith(("MPC_", "COM_", "MC_", "MIS_", "RTL_RETURN"))]
    assert px4_only == []
    out = b.send(param_set("GUID_TIMEOUT", 10.0))
    assert "outside [0.1, 5] s" in texts(out)[0]
    out = b.send(param_set("MOT_THST_HOVER", 0.5))
    assert "read-only" in texts(out)[0]


# --------------------------------------------------------------------------- physics, no network

def _sim(**ardupilot):
    import dataclasses
    cfg = ap_cfg()
    if ardupilot:
        cfg = dataclasses.replace(cfg, ardupilot=dataclasses.replace(cfg.ardupilot, **ardupilot))
    return SimVehicle(cfg)


def _take_off(veh, alt=2.0):
    veh.handle(set_mode(GUIDED), "api")
    veh.handle(cmd(400, 1), "api")
    veh.handle(cmd(22, 0, 0, 0, 0, 0, 0, alt), "api")
    veh.advance(4000)
    assert veh.ap.mode is Mode.GUIDED and veh.physics.x[2] == pytest.approx(alt, abs=0.15)


def _stream(veh, msg, seconds, hz=100):
    m = wire(msg)
    for _ in range(int(seconds * hz)):
        veh.handle(m, "api")
        veh.advance(int(1000 / hz))


def test_climb_rate_semantics_fly_as_commanded():
    veh = _sim()
    _take_off(veh)
    _stream(veh, rates(thrust=0.5), 3.0)  # hold
    assert veh.physics.x[2] == pytest.approx(2.0, abs=0.1) and abs(veh.physics.x[5]) < 0.05
    _stream(veh, rates(thrust=1.0), 2.0)  # full climb: WPNAV_SPEED_UP
    assert veh.physics.x[5] == pytest.approx(2.5, abs=0.15)
    _stream(veh, rates(thrust=0.25), 2.0)  # a quarter: half of WPNAV_SPEED_DN down
    assert veh.physics.x[5] == pytest.approx(-0.75, abs=0.1)
    z = veh.physics.x[2]
    _stream(veh, attitude((1, 0, 0, 0), thrust=0.5), 2.0)  # the attitude path, holding
    assert veh.physics.x[2] == pytest.approx(z, abs=0.3) and abs(veh.physics.x[5]) < 0.05
    assert veh.physics.crash is None


def test_thrust_as_thrust_with_guid_options_8():
    veh = _sim(guid_options=8)
    _take_off(veh)
    _stream(veh, rates(thrust=HOVER), 1.0)
    assert abs(veh.physics.x[5]) < 0.2  # hover thrust hovers (no altitude loop: it drifts slowly)
    _stream(veh, rates(thrust=0.5), 0.5)  # 0.5 is twice the hover thrust, not "hold altitude"
    assert veh.physics.x[5] > 3.0


def test_guided_thrust_gets_arducopters_angle_boost_unless_atc_angle_boost_0():
    """mode_guided.cpp: set_throttle_out(thrust, apply_angle_boost=true): a tilted attitude
    setpoint with thrust = hover / cos(tilt) climbs unless ATC_ANGLE_BOOST = 0."""
    from quadlink.base.frames import euler_to_quat, quat_nwu_to_ned
    roll = math.radians(20.0)
    q = quat_nwu_to_ned(euler_to_quat((roll, 0.0, 0.0)))
    vz = {}
    for boost in (1, 0):
        veh = _sim(guid_options=8, atc_angle_boost=boost)
        _take_off(veh, 3.0)
        _stream(veh, attitude(q, thrust=HOVER / math.cos(roll)), 1.0)
        vz[boost] = veh.physics.x[5]
        d = veh.ap._offboard_demand
        assert d.angle_boost is bool(boost) and d.thrust_norm == pytest.approx(HOVER / math.cos(roll))
    assert abs(vz[0]) < 0.15  # the thrust the companion meant
    assert vz[1] > 0.3  # boosted twice: 1/cos(20 deg) = +6 % thrust, climbing
    b = Bench()
    _guided_in_air(b)
    b.send(rates(thrust=0.6))
    assert b.ap._offboard_demand.angle_boost is False  # a climb rate has its own vertical loop


def test_after_guid_timeout_the_vehicle_levels_and_holds_its_altitude():
    """ArduCopter keeps the last setpoint for GUID_TIMEOUT, then levels with zero climb rate
    (and drifts: there is no position hold in its angle control)."""
    veh = _sim(guid_options=8, atc_angle_boost=0)
    _take_off(veh, 5.0)
    from quadlink.base.frames import euler_to_quat, quat_nwu_to_ned
    roll = math.radians(10.0)
    q = quat_nwu_to_ned(euler_to_quat((-roll, 0.0, 0.0)))  # FRD roll right = NWU roll -10 deg
    _stream(veh, attitude(q, thrust=HOVER / math.cos(roll)), 0.5)
    veh.advance(2400)  # silence, still within GUID_TIMEOUT: the setpoint holds
    assert veh.physics.x[6] == pytest.approx(-roll, abs=0.02)
    veh.advance(600)  # past GUID_TIMEOUT after the last setpoint
    z0 = veh.physics.x[2]
    veh.advance(2000)
    x = veh.physics.x
    assert abs(x[6]) < 0.01 and abs(x[7]) < 0.01  # level
    assert abs(x[5]) < 0.1 and x[2] == pytest.approx(z0, abs=0.3)  # zero climb rate
    assert abs(x[4]) > 1.0  # drifting east (NWU -y), as ArduCopter's angle control does
    assert veh.ap.mode is Mode.GUIDED and veh.ap.armed and veh.physics.crash is None
    assert "GUID_TIMEOUT" in " ".join(m.text for _, m in veh.drain() if m.get_type() == "STATUSTEXT")


def test_land_descends_at_land_speed_and_disarms_on_touchdown_staying_in_land():
    veh = _sim()
    _take_off(veh)
    veh.handle(set_mode(LAND), "api")
    t0 = veh.now
    veh.advance(2000)
    assert veh.physics.x[5] == pytest.approx(-0.5, abs=0.05)  # LAND_SPEED 50 cm/s
    while veh.ap.armed and veh.now - t0 < 10.0:
        veh.advance(100)
    assert not veh.ap.armed and veh.physics.landed and veh.physics.crash is None
    assert 2.0 / 0.5 < veh.now - t0 < 2.0 / 0.5 + 1.0 + 1.5  # descent, then the land detector
    assert veh.ap.mode is Mode.LAND  # ArduPilot stays in LAND, which is not armable
    veh.handle(cmd(400, 1), "api")
    assert not veh.ap.armed


def test_rtl_climbs_to_rtl_alt_returns_and_lands_in_rtl():
    veh = _sim(rtl_alt_cm=300.0)
    _take_off(veh)
    _stream(veh, mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b110111111000, 4.0, 3.0, -2.0, 0, 0, 0, 0, 0, 0, 0, 0), 6.0)
    assert veh.physics.x[:2] == pytest.approx((4.0, -3.0), abs=0.2)  # GUIDED position target, NED -> NWU
    veh.handle(cmd(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH), "api")
    peak = 0.0
    shown = set()
    for _ in range(300):
        veh.advance(100)
        peak = max(peak, veh.physics.x[2])
        shown.add(veh.ap.custom_mode)
        if not veh.ap.armed:
            break
    assert peak == pytest.approx(3.0, abs=0.3) and shown == {RTL}
    assert not veh.ap.armed and veh.physics.crash is None and math.hypot(*veh.physics.x[:2]) < 0.2


# --------------------------------------------------------------------------- real links

@pytest.fixture
def ardupilot():
    """make(**kw) -> (server, udp client): the ArduPilot vehicle, its UDP link sending to the
    client, its TCP server on a free port; stopped at the end."""
    made = []

    def make(lockstep=True, speed=1.0, **kw):
        udp = Client()
        from quadlink.cli.sim import make_server
        srv = make_server(autopilot="ardupilot", lockstep=lockstep, speed=speed, tcp_port=0,
                          udp_bind_port=0, udp_remote_port=udp.port, **kw)
        udp.dst = ("127.0.0.1", srv.ports["gcs"])
        made.append((srv, udp))
        srv.start()
        udp.wait_type("HEARTBEAT", 3.0)
        return srv, udp

    yield make
    for srv, udp in made:
        srv.stop()
        udp.close()
        assert srv.vehicle.handler_errors == 0, srv.vehicle.last_error


def test_udp_lockstep_guided_takeoff_rate_setpoints_loiter_land(ardupilot):
    srv, c = ardupilot()
    assert c.last["HEARTBEAT"].autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA and c.mode == STABILIZE
    assert c.param_set("GUID_OPTIONS", 8.0).param_value == 8.0
    c.step(CLOCK)  # out of the lockstep vehicle's real-time fallback
    assert c.command(176, 1, GUIDED).result == ACCEPTED
    assert c.command(400, 1).result == ACCEPTED
    assert c.command(22, 0, 0, 0, 0, 0, 0, 2.0).result == ACCEPTED
    c.fly_until(CLOCK, lambda: any("Takeoff done" in t for t in c.texts), 5.0, "takeoff to 2 m")
    assert c.mode == GUIDED and c.pos[2] == pytest.approx(-2.0, abs=0.15)  # the clock ticked, takeoff untouched
    # rate setpoints in GUIDED: hover thrust (thrust is thrust: GUID_OPTIONS = 8)
    z0 = c.pos[2]
    c.step(mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, HOVER), 200)
    assert c.pos[2] == pytest.approx(z0, abs=0.6) and srv.vehicle.ap.stats.setpoints_accepted == 200
    # LOITER holds and refuses them, saying why
    assert c.command(176, 1, LOITER).result == ACCEPTED
    c.step(rates(thrust=HOVER), 5)
    assert any("SET_ATTITUDE_TARGET ignored in LOITER" in t for t in c.texts), c.texts
    assert c.command(176, 1, LAND).result == ACCEPTED
    c.fly_until(CLOCK, lambda: not c.armed, 8.0, "LAND and disarm")
    assert c.mode == LAND and c.pos[2] == pytest.approx(0.0, abs=0.02)
    assert srv.vehicle.physics.crash is None


def _free_tcp_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_pymavlink_tcp_connects_like_to_ardupilot_sitl_and_flies(ardupilot):
    """mavutil's tcp: client, its ArduPilot helpers (mode names, arducopter_arm), at --speed 4."""
    from pymavlink import mavutil
    srv, _ = ardupilot(lockstep=False, speed=4.0)
    port = srv.ports["api"]
    m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=245, source_component=190)
    try:
        hb = m.wait_heartbeat(timeout=5.0)
        assert hb is not None and hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        assert m.flightmode == "STABILIZE" and "GUIDED_NOGPS" in m.mode_mapping()
        m.set_mode("GUIDED")
        ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=3.0)
        assert ack.command == 176 and ack.result == ACCEPTED
        m.arducopter_arm()
        assert m.recv_match(type="COMMAND_ACK", blocking=True, timeout=3.0).result == ACCEPTED
        m.mav.command_long_send(1, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 2.0)
        assert m.recv_match(type="COMMAND_ACK", blocking=True, timeout=3.0).result == ACCEPTED
        end = time.monotonic() + 5.0
        while time.monotonic() < end:
            gp = m.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=1.0)
            if gp is not None and gp.relative_alt > 1850:
                break
        else:
            raise AssertionError("no takeoff to 2 m over TCP")
        assert m.motors_armed() and m.flightmode == "GUIDED"
        m.set_mode("LAND")
        end = time.monotonic() + 5.0
        while m.motors_armed() and time.monotonic() < end:
            m.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
        assert not m.motors_armed() and m.flightmode == "LAND"
        assert srv.links["api"].connections == 1 and srv.links["api"].stats.bad_frames == 0
    finally:
        m.close()


def test_a_new_tcp_client_replaces_the_old_and_cli_ports_belong_to_the_personality(ardupilot):
    from quadlink.cli.sim import make_server
    from quadlink.base.config import ConfigError
    srv, _ = ardupilot(lockstep=False)
    port = srv.ports["api"]
    codec = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    socks = []
    for k in range(2):
        s = socket.create_connection(("127.0.0.1", port), timeout=2.0)
        socks.append(s)
        data = b""
        end = time.monotonic() + 3.0
        while b"\xfd" not in data and time.monotonic() < end:
            data += s.recv(4096)
        assert data, "no telemetry over TCP"
    assert srv.links["api"].connections == 2
    socks[1].sendall(mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(codec))
    end = time.monotonic() + 2.0
    while not srv.vehicle.ap.armed and time.monotonic() < end:
        time.sleep(0.02)
    assert srv.vehicle.ap.armed
    for s in socks:
        s.close()
    with pytest.raises(ConfigError, match="--api-port: px4 links, but the vehicle is ardupilot.*--tcp-port"):
        make_server(autopilot="ardupilot", api_bind_port=0)
    with pytest.raises(ConfigError, match="--tcp-port: ardupilot links, but the vehicle is px4"):
        make_server(tcp_port=_free_tcp_port())


def test_cli_sim_runs_as_ardupilot_and_config_key_is_validated(capsys, tmp_path):
    from quadlink.cli.main import main
    from quadlink.base.config import ConfigError
    rc = main(["sim", "--autopilot", "ardupilot", "--duration", "0.3", "--tcp-port", "0",
               "--udp-port", "0", "--udp-remote-port", "9", "--speed", "2", "--quiet"])
    out = capsys.readouterr().out
    assert rc == 0 and out.startswith("quadlink sim: ready tcp=") and "ArduCopter" in out, out
    vehicle = load_sim_config().path.parent / "vehicle.toml"
    bad = tmp_path / "sim.toml"
    bad.write_text(f'vehicle_file = "{vehicle}"\nautopilot = "arducopter"\n')
    with pytest.raises(ConfigError, match=r"sim.toml:2: key 'autopilot': unknown autopilot 'arducopter'.*ardupilot"):
        load_sim_config(bad)
    bad.write_text(f'vehicle_file = "{vehicle}"\nautopilot = "ardupilot"\n[ardupilot]\nguid_timeout = 2.0\n')
    with pytest.raises(ConfigError, match="did you mean 'guid_timeout_s'"):
        load_sim_config(bad)
    assert load_sim_config().autopilot == "px4"  # configs/sim.toml: PX4 unless asked
