"""The bundled vehicle over real UDP on 127.0.0.1, driven by pymavlink as a client would.

Every test gets its own vehicle on free ports (bind port 0; the vehicle's default
destination is the test client's own socket), so tests can run side by side. Flights run
in lockstep (fast, deterministic) or at --speed 10; only the rate and pacing checks run in
real time. Every wait is bounded.
"""
import collections
import math
import os
import select
import signal
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from quadlink.cli.sim import make_server  # noqa: E402
from sim_bridge.autopilot import px4_custom_mode  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
HOLD = px4_custom_mode(4, 3)
TAKEOFF = px4_custom_mode(4, 2)
LAND = px4_custom_mode(4, 6)
OFFBOARD = px4_custom_mode(6)
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
NAN = float("nan")


class Client:
    """A pymavlink codec on a raw UDP socket; keeps the latest message of each type."""

    def __init__(self, sysid=245, compid=191, signing_key=None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.dst = None
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        if signing_key is not None:
            s = self.mav.signing
            s.secret_key, s.sign_outgoing, s.link_id = signing_key, True, 7
            s.timestamp = int((time.time() - 1420070400) * 100000)
        self.last = {}
        self.texts = []  # STATUSTEXTs, MAVLink 2 chunks joined
        self.counts = {}
        self.inbox = collections.deque()  # received, not yet looked at by wait()
        self._chunks = {}

    def send(self, msg):
        self.sock.sendto(msg.pack(self.mav), self.dst)
        self.mav.seq = (self.mav.seq + 1) % 256

    def pump(self, timeout_s=0.0):
        """Everything that arrives within timeout_s (returns as soon as something did)."""
        out = []
        r, _, _ = select.select([self.sock], [], [], timeout_s)
        while r:
            try:
                data, _ = self.sock.recvfrom(65536)
            except BlockingIOError:
                break
            for m in self.mav.parse_buffer(data) or []:
                t = m.get_type()
                if t == "BAD_DATA":
                    continue
                self.last[t] = m
                self.counts[t] = self.counts.get(t, 0) + 1
                if t == "STATUSTEXT":
                    self._statustext(m)
                out.append(m)
            r, _, _ = select.select([self.sock], [], [], 0.0)
        self.inbox.extend(out)
        return out

    def _statustext(self, m):
        if m.id == 0:
            self.texts.append(m.text)
        elif m.id in self._chunks:
            self.texts[self._chunks[m.id]] += m.text
        else:
            self._chunks[m.id] = len(self.texts)
            self.texts.append(m.text)

    def wait(self, pred, timeout_s=5.0, what="message"):
        """The first message, received or still to come, that satisfies pred (earlier ones
        are dropped from the inbox)."""
        end = time.monotonic() + timeout_s
        while True:
            while self.inbox:
                m = self.inbox.popleft()
                if pred(m):
                    return m
            if time.monotonic() >= end:
                raise AssertionError(f"no {what} within {timeout_s} s; last texts: {self.texts[-5:]}")
            self.pump(min(0.05, max(0.0, end - time.monotonic())))

    def wait_type(self, t, timeout_s=5.0, cond=lambda m: True):
        return self.wait(lambda m: m.get_type() == t and cond(m), timeout_s, t)

    def command(self, command, *params, timeout_s=3.0):
        p = list(params) + [0.0] * (7 - len(params))
        self.send(mavlink.MAVLink_command_long_message(1, 1, command, 0, *p))
        return self.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command, timeout_s,
                         f"COMMAND_ACK for {command}")

    def param_set(self, name, value):
        self.send(mavlink.MAVLink_param_set_message(1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32))
        return self.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, 3.0, f"PARAM_VALUE {name}")

    # lockstep: one setpoint = one step of 1/QL_LOCKSTEP_HZ; wait for its stamped telemetry
    def step(self, setpoint, n=1):
        for _ in range(n):
            t_prev = self.last["LOCAL_POSITION_NED"].time_boot_ms if "LOCAL_POSITION_NED" in self.last else -1
            self.send(setpoint)
            self.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms > t_prev, 2.0,
                      "lockstep LOCAL_POSITION_NED")
            # the ATTITUDE of the same step was sent just before it
            if "ATTITUDE" in self.last:
                assert self.last["ATTITUDE"].time_boot_ms == self.last["LOCAL_POSITION_NED"].time_boot_ms

    def fly_until(self, setpoint, cond, max_sim_s, what):
        t0 = self.t_ms
        while self.t_ms - t0 < max_sim_s * 1000.0:
            self.step(setpoint() if callable(setpoint) else setpoint)
            if cond():
                return (self.t_ms - t0) / 1000.0
        raise AssertionError(f"{what} not within {max_sim_s} s simulated; texts: {self.texts[-6:]}; "
                             f"pos {self.pos}")

    @property
    def t_ms(self):
        return self.last["LOCAL_POSITION_NED"].time_boot_ms

    @property
    def pos(self):
        lp = self.last["LOCAL_POSITION_NED"]
        return (lp.x, lp.y, lp.z)

    @property
    def mode(self):
        return self.last["HEARTBEAT"].custom_mode

    @property
    def armed(self):
        return bool(self.last["HEARTBEAT"].base_mode & ARMED)

    def close(self):
        self.sock.close()


def rates(p=0.0, q=0.0, r=0.0, thrust=None):
    return mavlink.MAVLink_set_attitude_target_message(
        0, 1, 1, mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE, [1, 0, 0, 0], p, q, r,
        HOVER if thrust is None else thrust)


def attitude(q, thrust=None):
    return mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 7, list(q), 0, 0, 0,
                                                       HOVER if thrust is None else thrust)


def position(x, y, z, yaw=NAN):
    mask = 8 | 16 | 32 | 64 | 128 | 256 | 2048 | (1024 if math.isnan(yaw) else 0)
    return mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, mask, x, y, z, 0, 0, 0, 0, 0, 0, 0 if math.isnan(yaw) else yaw, 0)


def _hover():
    from sim_bridge.vehicle_config import load_sim_config
    v = load_sim_config().vehicle
    return v.mass_kg * v.g_m_s2 / v.thrust_max_n


HOVER = _hover()


@pytest.fixture
def vehicle():
    """make(lockstep=..., speed=...) -> (server, api client, gcs client), stopped at the end."""
    made = []

    def make(lockstep=True, speed=1.0, signing_key=None, **kw):
        api, gcs = Client(signing_key=signing_key), Client(signing_key=signing_key)
        srv = make_server(lockstep=lockstep, speed=speed, api_bind_port=0, gcs_bind_port=0,
                          api_remote_port=api.port, gcs_remote_port=gcs.port, **kw)
        api.dst = ("127.0.0.1", srv.ports["api"])
        gcs.dst = ("127.0.0.1", srv.ports["gcs"])
        made.append((srv, api, gcs))
        srv.start()
        api.wait_type("LOCAL_POSITION_NED", 3.0)  # the power-on telemetry, t = 0
        return srv, api, gcs

    yield make
    for srv, api, gcs in made:
        srv.stop()
        api.close()
        gcs.close()
        assert srv.vehicle.handler_errors == 0, srv.vehicle.last_error


def _take_off(api, alt=2.5):
    """Lockstep: arm in Hold, NAV_TAKEOFF, fly until Hold at altitude."""
    api.step(rates(thrust=0.0))
    assert api.command(400, 1).result == mavlink.MAV_RESULT_ACCEPTED
    assert api.command(22, 0, 0, 0, 0, 0, 0, NAN).result == mavlink.MAV_RESULT_ACCEPTED
    api.fly_until(rates(thrust=0.0), lambda: "HEARTBEAT" in api.last and api.mode == HOLD
                  and abs(api.pos[2] + alt) < 0.15, 12.0, "takeoff to Hold")


# --------------------------------------------------------------------------- identity, units

def test_connect_identity_and_telemetry_units(vehicle):
    srv, api, _ = vehicle(lockstep=True)
    hb = api.last["HEARTBEAT"]  # of the power-on telemetry
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR and hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and not hb.base_mode & ARMED
    assert hb.custom_mode == HOLD == 0x03040000
    assert hb.get_msgbuf()[0] == 0xFD  # MAVLink 2 framing
    _take_off(api)
    home = srv.cfg.home
    # north 3 m, east 2 m, up 2.5 m, facing east (NED yaw +90 deg)
    api.step(position(3.0, 2.0, -2.5, math.pi / 2), 2)
    assert api.command(176, 1, 6).result == mavlink.MAV_RESULT_ACCEPTED, api.texts
    api.step(position(3.0, 2.0, -2.5, math.pi / 2), 800)  # PX4 gains: ~12 % overshoot, settled in 8 s
    lp, att, gp = api.last["LOCAL_POSITION_NED"], api.last["ATTITUDE"], api.last["GLOBAL_POSITION_INT"]
    # MAVLink definitions (pymavlink's generated units) and our values agree
    units = mavlink.MAVLink_global_position_int_message.fieldunits_by_name
    assert (units["lat"], units["alt"], units["relative_alt"], units["vx"], units["hdg"]) == \
        ("degE7", "mm", "mm", "cm/s", "cdeg")
    assert mavlink.MAVLink_attitude_message.fieldunits_by_name["rollspeed"] == "rad/s"
    # NED: x north, y east, z down
    assert lp.x == pytest.approx(3.0, abs=0.05) and lp.y == pytest.approx(2.0, abs=0.05)
    assert lp.z == pytest.approx(-2.5, abs=0.05)
    assert gp.lat > home.lat_deg * 1e7 and gp.lon > home.lon_deg * 1e7  # north-east of home
    assert gp.lat - home.lat_deg * 1e7 == pytest.approx(math.degrees(3.0 / 6371000.0) * 1e7, abs=6)
    east_degE7 = math.degrees(2.0 / (6371000.0 * math.cos(math.radians(home.lat_deg)))) * 1e7
    assert gp.lon - home.lon_deg * 1e7 == pytest.approx(east_degE7, abs=6)
    assert gp.alt == pytest.approx((home.alt_m + 2.5) * 1000.0, abs=50)
    assert gp.relative_alt == pytest.approx(2500, abs=50)
    assert gp.hdg == pytest.approx(9000, abs=150)  # cdeg
    assert att.yaw == pytest.approx(math.pi / 2, abs=0.03)  # rad, NED: +90 deg is east
    alt = api.last["ALTITUDE"]
    assert alt.altitude_relative == pytest.approx(2.5, abs=0.05)
    assert alt.altitude_amsl == pytest.approx(home.alt_m + 2.5, abs=0.05)
    # quaternion (w, x, y, z), FRD -> NED: same attitude as ATTITUDE's Euler angles
    aq = api.last["ATTITUDE_QUATERNION"]
    from quadlink.base.frames import quat_to_euler
    e = quat_to_euler((aq.q1, aq.q2, aq.q3, aq.q4))
    assert e == pytest.approx((att.roll, att.pitch, att.yaw), abs=0.01)
    assert aq.q1 == pytest.approx(math.cos(math.pi / 4), abs=0.02) and aq.q4 == pytest.approx(math.sin(math.pi / 4), abs=0.02)
    hp = api.command(512, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
    assert hp.result == mavlink.MAV_RESULT_ACCEPTED
    home_msg = api.wait_type("HOME_POSITION", 2.0)
    assert (home_msg.latitude, home_msg.longitude, home_msg.altitude) == (
        round(home.lat_deg * 1e7), round(home.lon_deg * 1e7), round(home.alt_m * 1000))
    # time stamps are simulation time: 10 ms per lockstep step
    t0 = api.t_ms
    api.step(position(3.0, 2.0, -2.5, math.pi / 2), 5)
    assert api.t_ms - t0 == 50


# --------------------------------------------------------------------------- flight

def test_takeoff_hold_land_auto_disarm(vehicle):
    srv, api, _ = vehicle(lockstep=True)
    _take_off(api)
    api.step(rates(thrust=0.0), 20)
    assert api.last["EXTENDED_SYS_STATE"].landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
    x0 = api.pos
    api.step(rates(thrust=0.0), 300)  # 3 s of Hold
    assert api.pos == pytest.approx(x0, abs=0.1) and api.pos[2] == pytest.approx(-2.5, abs=0.1)
    assert api.command(21).result == mavlink.MAV_RESULT_ACCEPTED
    api.fly_until(rates(thrust=0.0), lambda: api.mode == LAND, 2.0, "LAND mode")
    t_land = api.fly_until(rates(thrust=0.0), lambda: not api.armed, 12.0, "auto-disarm after landing")
    assert api.pos[2] == pytest.approx(0.0, abs=0.01)
    assert any("auto-disarmed" in t for t in api.texts), api.texts
    assert 2.5 / 0.7 < t_land < 2.5 / 0.7 + 2.0 + 2.0  # descent at MPC_LAND_SPEED, then COM_DISARM_LAND
    assert srv.vehicle.physics.crash is None


def test_offboard_rate_setpoints_act_like_the_physics_says(vehicle):
    srv, api, _ = vehicle(lockstep=True)
    _take_off(api)
    api.step(rates(), 2)
    ack = api.command(176, 1, 6)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED, api.texts
    api.fly_until(rates(), lambda: api.mode == OFFBOARD, 1.5, "OFFBOARD in HEARTBEAT")
    # thrust above hover climbs (NED z decreases)
    z0 = api.pos[2]
    api.step(rates(thrust=HOVER + 0.05), 50)
    assert api.last["LOCAL_POSITION_NED"].vz < -0.7 and api.pos[2] < z0 - 0.15
    api.step(rates(thrust=HOVER - 0.05), 50)  # brake
    assert abs(api.last["LOCAL_POSITION_NED"].vz) < 0.3
    # ATTITUDE_TARGET echoes a rate setpoint
    api.step(rates(q=0.5), 2)
    # a positive FRD pitch rate pitches the nose up
    p0 = api.last["ATTITUDE"].pitch
    api.step(rates(q=0.5), 40)
    att = api.last["ATTITUDE"]
    assert att.pitchspeed == pytest.approx(0.5, abs=0.1) and att.pitch > p0 + 0.12
    at = api.last["ATTITUDE_TARGET"]
    assert at.type_mask == mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
    assert at.body_pitch_rate == pytest.approx(0.5) and at.thrust == pytest.approx(HOVER, abs=1e-6)
    # level again with the attitude (quaternion) path
    api.step(attitude((1, 0, 0, 0)), 150)
    assert abs(api.last["ATTITUDE"].pitch) < 0.02 and abs(api.last["ATTITUDE"].roll) < 0.02
    # a positive yaw rate turns clockwise seen from above: NED yaw increases
    y0 = api.last["ATTITUDE"].yaw
    api.step(rates(r=0.5), 100)
    att = api.last["ATTITUDE"]
    assert att.yawspeed == pytest.approx(0.5, abs=0.1)
    assert 0.3 < (att.yaw - y0) % (2 * math.pi) < 0.6
    # attitude quaternion (w, x, y, z): 10 deg roll right, keeping the heading
    yaw = att.yaw
    from quadlink.base.frames import euler_to_quat
    q = euler_to_quat((math.radians(10.0), 0.0, yaw))
    api.step(attitude(q, HOVER / math.cos(math.radians(10.0))), 150)
    att = api.last["ATTITUDE"]
    assert att.roll == pytest.approx(math.radians(10.0), abs=0.01) and abs(att.pitch) < 0.01
    at = api.last["ATTITUDE_TARGET"]
    assert at.type_mask == 0 and tuple(at.q) == pytest.approx(q, abs=1e-3)
    # the torque path (SET_ACTUATOR_CONTROL_TARGET group 0): a positive FRD roll moment rolls right
    api.step(attitude((1, 0, 0, 0)), 150)
    api.step(mavlink.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [0.01, 0, 0, HOVER, 0, 0, 0, 0]), 10)
    norm = srv.cfg.vehicle.kp_n_s2 * srv.cfg.vehicle.arm_m * srv.cfg.vehicle.rotor_speed_max_rad_s ** 2
    expected = 0.01 * norm / srv.cfg.vehicle.ixx_kg_m2 * 0.1  # rad/s after 0.1 s (drag negligible)
    assert api.last["ATTITUDE"].rollspeed == pytest.approx(expected, rel=0.15)
    api.step(attitude((1, 0, 0, 0)), 200)
    assert abs(api.last["ATTITUDE"].roll) < 0.02
    assert srv.vehicle.physics.crash is None and api.pos[2] < -1.0


def test_offboard_loss_hold_then_land_then_disarm(vehicle):
    """At --speed 4: COM_OF_LOSS_T = 1 s simulated is 0.25 s of wall time, far above the
    client's own jitter on a shared machine."""
    srv, api, _ = vehicle(lockstep=False, speed=4.0)
    api.send(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
    api.wait_type("HEARTBEAT", 3.0)
    assert api.param_set("QL_OF_LAND_T", 1.0).param_value == 1.0
    assert api.param_set("MIS_TAKEOFF_ALT", 1.5).param_value == 1.5
    assert api.command(511, mavlink.MAVLINK_MSG_ID_HEARTBEAT, 20000).result == mavlink.MAV_RESULT_ACCEPTED
    assert api.command(400, 1).result == mavlink.MAV_RESULT_ACCEPTED
    assert api.command(22, 0, 0, 0, 0, 0, 0, NAN).result == mavlink.MAV_RESULT_ACCEPTED
    api.wait(lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == HOLD and api.pos[2] < -1.35, 5.0,
             "Hold after takeoff")
    sp = position(0.0, 0.0, -1.5)

    def stream(wall_s):  # ~200 Hz wall = 50 Hz simulated
        end = time.monotonic() + wall_s
        while time.monotonic() < end:
            api.send(sp)
            api.pump(0.005)

    stream(0.1)
    assert api.command(176, 1, 6).result == mavlink.MAV_RESULT_ACCEPTED, api.texts
    stream(0.3)
    api.pump(0.0)
    t_last_sp = api.last["ATTITUDE"].time_boot_ms
    events = []  # (sim ms, custom_mode, armed) from HEARTBEATs at 50 Hz
    end = time.monotonic() + 5.0
    while time.monotonic() < end:
        for m in api.pump(0.05):
            if m.get_type() == "HEARTBEAT":
                events.append((api.last["ATTITUDE"].time_boot_ms, m.custom_mode, bool(m.base_mode & ARMED)))
        if events and not events[-1][2]:
            break
    modes = []
    for t, mode, armed in events:
        if not modes or modes[-1][1:] != (mode, armed):
            modes.append((t, mode, armed))
    assert [(m, a) for _, m, a in modes] == [(OFFBOARD, True), (HOLD, True), (LAND, True), (HOLD, False)], \
        (modes, api.texts)
    t_hold, t_land, t_disarm = modes[1][0], modes[2][0], modes[3][0]
    p = srv.vehicle.ap.params
    assert t_hold - t_last_sp == pytest.approx(1000 * p["COM_OF_LOSS_T"], abs=100)
    assert t_land - t_hold == pytest.approx(1000 * p["QL_OF_LAND_T"], abs=40)
    assert t_disarm - t_land == pytest.approx(1000 * (1.5 / p["MPC_LAND_SPEED"] + p["COM_DISARM_LAND"]), abs=500)
    joined = " | ".join(api.texts)
    assert "offboard setpoints lost" in joined and "Failsafe: landing" in joined and "auto-disarmed" in joined
    assert srv.vehicle.physics.crash is None


def test_lockstep_falls_back_to_real_time_without_setpoints(vehicle):
    srv, api, _ = vehicle(lockstep=True)
    api.send(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
    api.step(rates(thrust=0.0), 3)
    t0 = api.t_ms
    time.sleep(0.5)
    api.pump(0.0)
    assert api.t_ms == t0  # frozen while the companion thinks
    time.sleep(1.0)
    api.pump(0.1)
    assert api.t_ms > t0 + 200  # after 1 s wall, real-time pacing
    api.step(rates(thrust=0.0), 2)
    t1 = api.t_ms
    time.sleep(0.3)
    api.pump(0.0)
    assert api.t_ms == t1  # and lockstep again


# --------------------------------------------------------------------------- refusals

def test_refusals_come_with_reasons(vehicle):
    srv, api, _ = vehicle(lockstep=True)
    # before any setpoint (lockstep: time stands still, commands are still answered)
    ack = api.command(176, 1, 6)
    assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED and "no setpoints" in api.texts[-1]
    api.step(rates(thrust=0.0), 2)
    ack = api.command(176, 1, 3)  # POSCTL
    assert ack.result == mavlink.MAV_RESULT_DENIED and "POSCTL needs manual control" in api.texts[-1]
    srv_ap = srv.vehicle.ap
    ack = api.command(22, 0, 0, 0, 0, 0, 0, srv.cfg.home.alt_m - 1.0)
    assert ack.result == mavlink.MAV_RESULT_DENIED and "Takeoff denied" in api.texts[-1]
    assert api.command(21).result == mavlink.MAV_RESULT_ACCEPTED
    ack = api.command(400, 1)
    assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert any("Arming denied: not possible in AUTO.LAND" in t for t in api.texts[-2:]), api.texts
    ack = api.command(mavlink.MAV_CMD_DO_SET_SERVO, 1, 1500)
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
    n0 = srv_ap.stats.setpoints_rejected
    api.step(rates(thrust=float("nan")), 1)
    api.step(rates(thrust=1.5), 1)
    assert srv_ap.stats.setpoints_rejected == n0 + 2
    assert any("Setpoint rejected" in t for t in api.texts), api.texts
    api.fly_until(rates(thrust=0.0), lambda: api.last["SYS_STATUS"].errors_count1 >= n0 + 2, 1.0,
                  "SYS_STATUS counting the rejections")
    assert api.last["SYS_STATUS"].errors_count1 == n0 + 2


def test_parameters_read_and_set(vehicle):
    srv, api, _ = vehicle(lockstep=True)
    api.step(rates(thrust=0.0))
    api.send(mavlink.MAVLink_param_request_list_message(1, 1))
    got = {}
    end = time.monotonic() + 3.0
    while time.monotonic() < end:
        for m in api.pump(0.05):
            if m.get_type() == "PARAM_VALUE":
                got[m.param_id] = m
        if got and len(got) == next(iter(got.values())).param_count:
            break
    api.inbox.clear()
    v = srv.cfg.vehicle
    assert got["QL_MASS_KG"].param_value == pytest.approx(v.mass_kg)
    assert got["QL_ROT_MAX"].param_value == pytest.approx(v.rotor_speed_max_rad_s)
    assert got["QL_KP"].param_value == pytest.approx(v.kp_n_s2, rel=1e-6)
    assert got["QL_CD"].param_value == pytest.approx(v.cd_nm_s2, rel=1e-6)
    assert got["QL_ARM_M"].param_value == pytest.approx(v.arm_m)
    assert got["QL_LOCKSTEP_HZ"].param_value == 100.0
    assert got["MPC_THR_HOVER"].param_value == pytest.approx(HOVER, rel=1e-6)
    assert all(m.param_type == mavlink.MAV_PARAM_TYPE_REAL32 for m in got.values())
    assert sorted(m.param_index for m in got.values()) == list(range(len(got)))
    assert api.param_set("COM_OF_LOSS_T", 0.7).param_value == pytest.approx(0.7)
    assert api.param_set("COM_OF_LOSS_T", float("nan")).param_value == pytest.approx(0.7)
    assert "must be finite" in api.texts[-1]
    assert api.param_set("QL_MASS_KG", 2.0).param_value == pytest.approx(v.mass_kg)
    assert "read-only" in api.texts[-1]
    api.send(mavlink.MAVLink_param_set_message(1, 1, b"NOPE", 1.0, 9))
    api.wait_type("STATUSTEXT", 2.0, lambda m: "unknown parameter" in m.text)
    # lockstep step size follows QL_LOCKSTEP_HZ
    assert api.param_set("QL_LOCKSTEP_HZ", 250.0).param_value == 250.0
    t0 = api.t_ms
    api.step(rates(thrust=0.0), 5)
    assert api.t_ms - t0 == 20


def test_signing_rejects_unsigned_and_accepts_signed(vehicle, tmp_path):
    key = bytes(range(1, 33))
    (tmp_path / "key").write_text(key.hex() + "\n")
    srv, api, _ = vehicle(lockstep=True, signing_key=key, signing_key_file=str(tmp_path / "key"))
    plain = Client()
    plain.dst = api.dst
    plain.send(mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    time.sleep(0.2)
    assert not srv.vehicle.ap.armed and srv.links["api"].stats.bad_signatures == 1
    wrong = Client(signing_key=bytes(range(2, 34)))
    wrong.dst = api.dst
    wrong.send(mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    time.sleep(0.2)
    assert not srv.vehicle.ap.armed and srv.links["api"].stats.bad_signatures == 2
    wrong.close()
    assert api.command(400, 1).result == mavlink.MAV_RESULT_ACCEPTED
    assert api.last["COMMAND_ACK"].get_signed()
    plain.close()


# --------------------------------------------------------------------------- rates, real time

def test_message_interval_request_message_and_unsupported(vehicle):
    srv, api, _ = vehicle(lockstep=False)
    api.send(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
    api.wait_type("HEARTBEAT", 3.0)
    assert api.command(511, mavlink.MAVLINK_MSG_ID_ALTITUDE, 1e6 / 40.0).result == mavlink.MAV_RESULT_ACCEPTED
    assert api.command(511, mavlink.MAVLINK_MSG_ID_VFR_HUD, -1).result == mavlink.MAV_RESULT_ACCEPTED
    api.send(mavlink.MAVLink_command_long_message(1, 1, 510, 0, mavlink.MAVLINK_MSG_ID_ALTITUDE, 0, 0, 0, 0, 0, 0))
    mi = api.wait_type("MESSAGE_INTERVAL", 2.0)
    assert mi.interval_us == 25000
    api.pump(0.05)
    n0 = dict(api.counts)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 2.0:
        api.pump(0.05)
    dt = time.monotonic() - t0
    n = {k: api.counts.get(k, 0) - n0.get(k, 0) for k in api.counts}
    assert n["ALTITUDE"] / dt == pytest.approx(40.0, rel=0.1)
    assert n.get("VFR_HUD", 0) == 0
    ack = api.command(512, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    av = api.wait_type("AUTOPILOT_VERSION", 2.0)
    assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    assert api.command(mavlink.MAV_CMD_DO_SET_SERVO, 1, 1500).result == mavlink.MAV_RESULT_UNSUPPORTED
    assert api.command(512, 65000).result == mavlink.MAV_RESULT_UNSUPPORTED


@pytest.mark.soak  # pacing quality (lateness p50/p99) needs an uncontended core: runs serially
def test_two_clients_keep_their_rates_and_real_time_pacing(vehicle):
    """One client on each link (api, gcs); two on the gcs link: test_two_gcs_clients_..."""
    srv, api, gcs = vehicle(lockstep=False)
    for c in (api, gcs):
        c.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
        c.wait_type("HEARTBEAT", 3.0)
    assert gcs.command(511, mavlink.MAVLINK_MSG_ID_ATTITUDE, 1e6 / 50.0).result == mavlink.MAV_RESULT_ACCEPTED
    assert api.command(511, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 1e6 / 100.0).result == mavlink.MAV_RESULT_ACCEPTED
    for c in (api, gcs):
        c.pump(0.05)
    n0 = {id(c): dict(c.counts) for c in (api, gcs)}
    t_sim0 = api.last["ATTITUDE"].time_boot_ms
    t0 = time.monotonic()
    while time.monotonic() - t0 < 3.0:
        r, _, _ = select.select([api.sock, gcs.sock], [], [], 0.05)
        for c in (api, gcs):
            if c.sock in r:
                c.pump(0.0)
    dt = time.monotonic() - t0
    sim_dt = (api.last["ATTITUDE"].time_boot_ms - t_sim0) / 1000.0

    def rate(c, t):
        return (c.counts.get(t, 0) - n0[id(c)].get(t, 0)) / dt

    achieved = {"api ATTITUDE": (rate(api, "ATTITUDE"), srv.cfg.rates["api"]["ATTITUDE"]),
                "api LOCAL_POSITION_NED": (rate(api, "LOCAL_POSITION_NED"), 100.0),
                "api ATTITUDE_QUATERNION": (rate(api, "ATTITUDE_QUATERNION"), srv.cfg.rates["api"]["ATTITUDE_QUATERNION"]),
                "gcs ATTITUDE": (rate(gcs, "ATTITUDE"), 50.0),
                "gcs LOCAL_POSITION_NED": (rate(gcs, "LOCAL_POSITION_NED"), srv.cfg.rates["gcs"]["LOCAL_POSITION_NED"])}
    print("achieved vs requested Hz:", {k: (round(a, 1), r) for k, (a, r) in achieved.items()})
    for name, (got, want) in achieved.items():
        assert got == pytest.approx(want, rel=0.1), (name, got, want)
    assert sim_dt == pytest.approx(dt, rel=0.05)  # real time: simulated time tracks the wall clock
    p = srv.pacing()
    print(f"pacing: ticks {p['ticks']} lateness p50 {p['p50_s'] * 1e3:.3f} ms p99 {p['p99_s'] * 1e3:.3f} ms "
          f"max {p['max_s'] * 1e3:.2f} ms resyncs {p['resyncs']}")
    # a shared 2-core machine puts single ticks 4-8 ms late now and then (docs/performance.md)
    assert p["p50_s"] < 0.001 and p["p99_s"] < 0.010 and p["resyncs"] == 0


def test_two_gcs_clients_both_get_the_gcs_streams(vehicle):
    """The gcs link is multi-peer (sim_bridge.server.UdpLink): two ground stations on it both
    get every stream at its rate; on a single-peer link the second would take it from the first."""
    srv, api, gcs = vehicle(lockstep=False)
    gcs2 = Client(sysid=246, compid=190)
    gcs2.dst = gcs.dst
    try:
        for c in (gcs, gcs2):
            c.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, 8, 0, 0, 4, 3))
        for c in (gcs, gcs2):
            c.wait_type("HEARTBEAT", 3.0)
        assert gcs.command(511, mavlink.MAVLINK_MSG_ID_ATTITUDE, 1e6 / 50.0).result == mavlink.MAV_RESULT_ACCEPTED
        # the ack goes to both, as a router forwards it
        gcs2.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == 511, 2.0, "the other GCS's ack")
        for c in (gcs, gcs2, api):
            c.pump(0.05)  # what queued up before the window
        n0 = {id(c): dict(c.counts) for c in (gcs, gcs2, api)}
        t0 = next_hb = time.monotonic()
        while time.monotonic() - t0 < 3.0:
            if time.monotonic() >= next_hb:  # ground stations heartbeat at 1 Hz
                for c in (gcs, gcs2):
                    c.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, 8, 0, 0, 4, 3))
                next_hb += 1.0
            r, _, _ = select.select([gcs.sock, gcs2.sock, api.sock], [], [], 0.05)
            for c in (gcs, gcs2, api):
                if c.sock in r:
                    c.pump(0.0)
        dt = time.monotonic() - t0

        def rate(c, t):
            return (c.counts.get(t, 0) - n0[id(c)].get(t, 0)) / dt

        got = {"gcs ATTITUDE": (rate(gcs, "ATTITUDE"), 50.0), "gcs2 ATTITUDE": (rate(gcs2, "ATTITUDE"), 50.0),
               "gcs HEARTBEAT": (rate(gcs, "HEARTBEAT"), 1.0), "gcs2 HEARTBEAT": (rate(gcs2, "HEARTBEAT"), 1.0),
               "api ATTITUDE": (rate(api, "ATTITUDE"), srv.cfg.rates["api"]["ATTITUDE"])}
        print("two GCS clients, achieved vs requested Hz:", {k: (round(a, 1), r) for k, (a, r) in got.items()})
        for name, (a, want) in got.items():
            tol = 0.1 if want > 1.0 else 0.34  # heartbeats: 2..4 in the 3 s window
            assert a == pytest.approx(want, rel=tol), (name, a, want)
        link = srv.links["gcs"]
        assert set(link.peers) == {("127.0.0.1", gcs.port), ("127.0.0.1", gcs2.port)}
        assert (link.stats.peers_added, link.stats.peers_expired, link.stats.peers_evicted) == (2, 0, 0)
        assert srv.links["api"].peer == ("127.0.0.1", api.port) and not srv.links["api"].peers
        assert " peers=2 " in srv._status_line(time.monotonic(), (srv.t_wall0, 0.0)) + " "
    finally:
        gcs2.close()


def _multi_peer_link(remote_port, **kw):
    from sim_bridge.server import UdpLink
    return UdpLink("gcs", ("127.0.0.1", 0), ("127.0.0.1", remote_port), 1, 1, multi_peer=True, **kw)


def _speak(link, *clients, expect=None):
    """Each client sends the link a HEARTBEAT; the link reads every datagram (bounded wait) and
    delivers `expect` of them (default: all)."""
    for c in clients:
        c.dst = ("127.0.0.1", link.port)
        c.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, 8, 0, 0, 4, 3))
    got, end = 0, time.monotonic() + 2.0
    n_end = link.stats.rx_datagrams + len(clients)
    while link.stats.rx_datagrams < n_end and time.monotonic() < end:
        select.select([link.sock], [], [], 0.05)
        got += len(link.receive())
    assert got == (len(clients) if expect is None else expect), (got, expect)


def _reached(link, clients):
    """The link sends one frame; which of the clients get it (loopback: at once, or never)."""
    link.send(mavlink.MAVLink_system_time_message(0, 0))
    out = set()
    for i, c in enumerate(clients):
        r, _, _ = select.select([c.sock], [], [], 0.2 if i == 0 else 0.02)
        if r and any(m.get_type() == "SYSTEM_TIME" for m in c.pump(0.0)):
            out.add(c)
    return out


def test_gcs_peers_expire_after_silence_but_the_latest_is_kept():
    default, a, b, c = (Client(sysid=240 + i) for i in range(4))
    link = _multi_peer_link(default.port, peer_timeout_s=0.3)
    every = (default, a, b, c)
    try:
        assert _reached(link, every) == {default}  # nobody has spoken: the default remote only
        _speak(link, a, b, c)
        assert _reached(link, every) == {a, b, c}
        end = time.monotonic() + 0.7  # a and b keep talking, c falls silent
        while time.monotonic() < end:
            _speak(link, a, b)
            time.sleep(0.05)
        assert _reached(link, every) == {a, b}
        assert link.stats.peers_expired == 1
        time.sleep(0.5)  # everyone silent: b spoke last and stays
        assert _reached(link, every) == {b}
        assert list(link.peers) == [("127.0.0.1", b.port)] and link.peer == ("127.0.0.1", b.port)
        assert (link.stats.peers_added, link.stats.peers_expired, link.stats.peers_evicted) == (3, 2, 0)
        time.sleep(0.5)
        assert _reached(link, every) == {b}  # ... for ever: one client behaves as on a single-peer link
        _speak(link, c)  # a returning peer is added again; b, silent for longer than the timeout,
        assert _reached(link, every) == {c}  # is no longer the most recent and goes
        assert (link.stats.peers_added, link.stats.peers_expired) == (4, 3)
        _speak(link, b)
        assert _reached(link, every) == {b, c} and link.stats.peers_added == 5
    finally:
        link.close()
        for cl in every:
            cl.close()


def test_a_ninth_gcs_peer_evicts_the_least_recently_heard():
    clients = [Client(sysid=200 + i) for i in range(10)]
    spoofers = [Client(sysid=100 + i) for i in range(40)]
    link = _multi_peer_link(clients[0].port)
    try:
        _speak(link, *clients[:9])
        assert len(link.peers) == 8 and ("127.0.0.1", clients[0].port) not in link.peers
        assert (link.stats.peers_added, link.stats.peers_evicted) == (9, 1)
        assert _reached(link, clients) == set(clients[1:9])
        _speak(link, clients[1])  # heard again: now the most recent, clients[2] the oldest
        _speak(link, clients[9])
        assert _reached(link, clients) == {clients[1], *clients[3:10]}
        assert link.stats.peers_evicted == 2
        _speak(link, *spoofers)  # valid frames from many addresses: the table stays at 8
        assert len(link.peers) == 8 and link.stats.peers_evicted == 42
        assert set(link.peers) == {("127.0.0.1", s.port) for s in spoofers[-8:]}
    finally:
        link.close()
        for c in clients + spoofers:
            c.close()


def test_unsigned_heartbeat_does_not_add_a_gcs_peer():
    key = bytes(range(1, 33))
    default, signed, unsigned = Client(), Client(signing_key=key), Client()
    wrong = Client(signing_key=bytes(range(2, 34)))
    from sim_bridge.server import UdpLink
    link = UdpLink("gcs", ("127.0.0.1", 0), ("127.0.0.1", default.port), 1, 1, key, 1, multi_peer=True)
    every = (default, signed, unsigned, wrong)
    try:
        _speak(link, unsigned)  # believed (allow-listed) ...
        assert not link.peers and link.stats.peers_added == 0
        assert _reached(link, every) == {default}  # ... but it does not make a peer
        _speak(link, signed)
        _speak(link, unsigned)
        _speak(link, wrong)  # a wrongly signed HEARTBEAT is allow-listed too (as the C library)
        wrong.send(mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
        wait_for = time.monotonic() + 2.0
        while link.stats.bad_signatures == 0 and time.monotonic() < wait_for:
            select.select([link.sock], [], [], 0.05)
            assert link.receive() == []  # a wrongly signed command: dropped
        assert link.stats.bad_signatures == 1
        assert list(link.peers) == [("127.0.0.1", signed.port)] and link.stats.peers_added == 1
        assert _reached(link, every) == {signed}
    finally:
        link.close()
        for c in every:
            c.close()


def test_gcs_link_is_multi_peer_and_api_single_peer_in_both_personalities():
    from sim_bridge.server import make_links
    from sim_bridge.vehicle_config import load_sim_config
    cfg = load_sim_config().with_ports(api_bind_port=0, gcs_bind_port=0, tcp_port=0, udp_bind_port=0)
    for autopilot in ("px4", "ardupilot"):
        links = make_links(cfg.with_autopilot(autopilot), None)
        try:
            assert links["gcs"].kind == "udp" and links["gcs"].multi_peer, autopilot
            assert links["gcs"].peer_timeout_s == 5.0 and links["gcs"].max_peers == 8
            assert not getattr(links["api"], "multi_peer", False), autopilot
        finally:
            for link in links.values():
                link.close()


# --------------------------------------------------------------------------- child process

def test_child_process_starts_serves_and_stops_cleanly_on_sigint():
    client = Client()
    cmd = [sys.executable, "-m", "quadlink.cli.sim", "--lockstep", "--api-port", "0", "--gcs-port", "0",
           "--api-remote-port", str(client.port), "--gcs-remote-port", str(client.port), "--quiet"]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        line = proc.stdout.readline()
        assert line.startswith("quadlink sim: ready api="), (line, proc.stderr.read() if proc.poll() is not None else "")
        api_port = int(line.split("api=")[1].split()[0])
        client.dst = ("127.0.0.1", api_port)
        client.send(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
        assert client.wait_type("HEARTBEAT", 3.0).autopilot == mavlink.MAV_AUTOPILOT_PX4
        client.step(rates(thrust=0.0), 10)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=5.0)
        assert proc.returncode == 0, err
        assert "stopped after" in out and "lockstep steps 10" in out, out
        assert "Traceback" not in err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        client.close()


def test_two_vehicles_side_by_side(vehicle):
    srv_a, a, _ = vehicle(lockstep=True)
    srv_b, b, _ = vehicle(lockstep=True)
    a.step(rates(thrust=0.0), 3)
    b.step(rates(thrust=0.0), 7)
    assert (a.t_ms, b.t_ms) == (30, 70)
    assert a.command(400, 1).result == mavlink.MAV_RESULT_ACCEPTED
    assert srv_a.vehicle.ap.armed and not srv_b.vehicle.ap.armed


def test_crash_disarms_says_why_and_reboot_resets(vehicle):
    srv, api, _ = vehicle(lockstep=True)
    _take_off(api)
    api.step(rates(thrust=0.0), 2)
    assert api.command(176, 1, 6).result == mavlink.MAV_RESULT_ACCEPTED
    api.fly_until(rates(thrust=0.0), lambda: not api.armed, 3.0, "crash")  # free fall from 2.5 m
    assert any(t.startswith("Crash: touchdown at") and "disarmed" in t for t in api.texts), api.texts
    api.step(rates(thrust=0.0), 100)
    assert api.last["HEARTBEAT"].system_status == mavlink.MAV_STATE_EMERGENCY
    assert api.command(400, 1).result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert "crashed" in api.texts[-1] and "reboot" in api.texts[-1]
    assert api.command(246, 1).result == mavlink.MAV_RESULT_ACCEPTED
    del api.last["LOCAL_POSITION_NED"]  # time_boot_ms restarts with the vehicle
    api.step(rates(thrust=0.0), 5)
    assert api.t_ms == 50
    assert api.pos == (0.0, 0.0, 0.0)
    assert api.last["HEARTBEAT"].system_status == mavlink.MAV_STATE_STANDBY
    assert api.command(400, 1).result == mavlink.MAV_RESULT_ACCEPTED


def test_lockstep_throughput_in_flight(vehicle):
    """Measures lockstep steps per second (printed with -s); fails only if pathological."""
    srv, api, _ = vehicle(lockstep=True)
    _take_off(api)
    n = 500
    t_sim0 = api.t_ms
    t0 = time.perf_counter()
    api.step(rates(), n)
    dt = time.perf_counter() - t0
    assert api.t_ms - t_sim0 == 10 * n  # exactly 1/QL_LOCKSTEP_HZ per setpoint
    per_s = n / dt
    print(f"lockstep in flight (vehicle in a thread of this process): {per_s:.0f} steps/s = "
          f"x{per_s / srv.vehicle.ap.params['QL_LOCKSTEP_HZ']:.1f} real time")
    assert per_s > 100.0


def test_quadlink_cli_sim_subcommand_runs_and_reports(capsys):
    from quadlink.cli.main import main
    rc = main(["sim", "--duration", "0.5", "--api-port", "0", "--gcs-port", "0",
               "--api-remote-port", "9", "--gcs-remote-port", "9", "--speed", "4"])
    out = capsys.readouterr().out
    assert rc == 0
    assert out.startswith("quadlink sim: ready api=") and "speed x4" in out
    # 0.5 s of wall time at x4 is 500 ticks of 4 ms simulated; a busy machine can leave the last
    # one or two due when the wall time runs out, so the ticks flown and the simulated time
    # they make must agree, and pacing must be close to x4
    m = re.search(r"stopped after 0\.5 s wall, (\d+\.\d) s simulated \(x(\d+\.\d+)\); "
                  r"real-time ticks (\d+),", out)
    assert m, out
    sim_s, ratio, ticks = float(m.group(1)), float(m.group(2)), int(m.group(3))
    assert 490 <= ticks <= 500 and sim_s == round(ticks * 0.004, 1), out
    assert 3.8 <= ratio <= 4.0, out
    assert main(["sim", "--config", "/nonexistent/sim.toml"]) == 2
    assert "file not found" in capsys.readouterr().err


def test_garbage_and_truncated_datagrams_are_counted_and_change_nothing(vehicle):
    srv, api, _ = vehicle(lockstep=True)
    intruder = Client()
    intruder.dst = api.dst
    intruder.sock.sendto(b"\x00\xff garbage \xfd\x09", api.dst)
    frame = mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(intruder.mav)
    intruder.sock.sendto(frame[:-3], api.dst)  # truncated: bad CRC
    corrupt = bytearray(frame)
    corrupt[12] ^= 0x55
    intruder.sock.sendto(bytes(corrupt), api.dst)
    time.sleep(0.2)
    stats = srv.links["api"].stats
    assert stats.rx_datagrams == 3 and stats.rx_msgs == 0 and stats.bad_frames >= 2
    assert not srv.vehicle.ap.armed
    assert srv.links["api"].peer[1] == api.port  # garbage does not steal the link
    assert api.command(400, 1).result == mavlink.MAV_RESULT_ACCEPTED
    intruder.close()
