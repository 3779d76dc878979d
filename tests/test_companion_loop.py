"""The offboard loop's parts (scheduler, setpoint encoding, telemetry -> State), the link's
connect errors on real loopback UDP/TCP, and whole flights against the fake PX4 of
test_companion_mission served over UDP with a stand-in controller (no dynamics: this checks
the plumbing, the log files and the failure paths; the bundled vehicle's flights are in
test_fly_*.py)."""
from __future__ import annotations

import math
import socket
import subprocess
import sys
import threading
import time

import pytest
from hypothesis import given, settings, strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from controllers.params import ModelParams
from controllers.types import Command, Diagnostics, Reference
from quadlink.base import frames
from quadlink.companion.flightlog import FIELDS, SIM_FIELDS, TLOG_NAME, CSV_NAME, read_csv
from quadlink.mavlink.link import BadUrl, ConnectError, connect, parse_url
from quadlink.companion.flyconfig import LawConfig, LinkConfig, LogConfig
from quadlink.companion.mission import Outcome, Target
from quadlink.companion.missionconfig import MissionConfig
from quadlink.companion.offboard import (FlyConfig, NonFiniteSetpoint, Scheduler, SetpointEncoder,
                               StateBuilder, ThrustScale, TorqueScale, fly, wait_until)
from quadlink.base.trajectories import Helix

from test_companion_mission import FakePX4


# --------------------------------------------------------------------------- scheduler

def test_scheduler_deadlines_are_absolute_and_do_not_drift():
    s = Scheduler(0.01, 5.0)
    now = 5.0
    for k in range(1000):
        assert s.deadline == pytest.approx(5.0 + k * 0.01, abs=1e-12)
        now = s.deadline + 0.003 * ((k * 7919) % 3) / 3  # late by 0..2 ms, never cumulative
        s.tick(now)
    assert s.misses == 0 and s.deadline == pytest.approx(5.0 + 1000 * 0.01)
    assert s.stats()["achieved_hz"] == pytest.approx(100.0, rel=1e-3)


def test_scheduler_skips_missed_deadlines_instead_of_bursting():
    s = Scheduler(0.004, 0.0)
    s.tick(0.0)
    s.tick(0.0305)  # served the 4 ms deadline 26.5 ms late: 8, 12, ... 28 ms are missed
    assert s.misses == 6 and s.deadline == pytest.approx(0.032)
    late = s.tick(0.032)
    assert late == pytest.approx(0.0) and s.misses == 6


def test_wait_until_sleeps_then_spins_to_the_deadline_on_a_fake_clock():
    t = [0.0]
    waits, wakes = [], []

    def clock():
        return t[0]

    def wait(dt):
        waits.append(dt)
        t[0] += dt

    def wake():
        wakes.append(t[0])
        t[0] += 1e-5  # a spin iteration costs 10 us

    wait_until(0.01, clock, wait, wake, spin_s=3e-4)
    assert waits[0] == pytest.approx(0.01 - 3e-4)
    assert 0.01 <= t[0] < 0.01 + 2e-5 and len(wakes) > 10


# --------------------------------------------------------------------------- setpoints

MODEL = ModelParams()
SCALE = ThrustScale(MODEL.thrust_max_n, MODEL.mass_kg * MODEL.g_m_s2 / MODEL.thrust_max_n)
TORQUE = TorqueScale.from_rotor(MODEL.kp_n_s2, MODEL.cd_nm_s2, MODEL.arm_m, MODEL.rotor_speed_max_rad_s)


def cmd(thrust=4.0, moment=(0.01, -0.02, 0.003), att=(0.1, -0.2, 0.3), rate=(0.4, 0.5, -0.6)):
    return Command(thrust, moment, att, rate, Diagnostics())


def test_rate_setpoint_is_frd_with_normalized_thrust_and_ignores_attitude():
    enc = SetpointEncoder("rates", Target(), SCALE)
    msg, vals = enc.encode(cmd())
    assert msg.get_type() == "SET_ATTITUDE_TARGET" and msg.type_mask == 128
    assert (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate) == pytest.approx((0.4, -0.5, 0.6))
    assert msg.thrust == pytest.approx(4.0 / MODEL.thrust_max_n)
    assert (msg.target_system, msg.target_component) == (1, 1)


@settings(max_examples=200)
@given(st.floats(-0.6, 0.6), st.floats(-0.6, 0.6), st.floats(-math.pi + 1e-3, math.pi - 1e-3))
def test_attitude_setpoint_quaternion_is_frd_to_ned(phi, th, psi):
    enc = SetpointEncoder("attitude", Target(), SCALE)
    msg, _ = enc.encode(cmd(att=(phi, th, psi)))
    assert msg.type_mask == 7
    roll, pitch, yaw = frames.quat_to_euler(tuple(msg.q))
    assert (roll, pitch) == pytest.approx((phi, -th), abs=1e-9)
    assert math.cos(yaw + psi) == pytest.approx(1.0)
    # the same as converting the NWU quaternion by the frame module's conjugation
    q_nwu = frames.euler_to_quat((phi, th, psi))
    q = frames.quat_nwu_to_ned(q_nwu)
    assert min(sum((a - b) ** 2 for a, b in zip(q, msg.q)),
               sum((a + b) ** 2 for a, b in zip(q, msg.q))) < 1e-12


def test_torque_setpoint_normalisation_matches_the_wire_contract():
    enc = SetpointEncoder("torque", Target(), SCALE, TORQUE)
    msg, _ = enc.encode(cmd(moment=(0.01, -0.02, 0.003)))
    assert msg.get_type() == "SET_ACTUATOR_CONTROL_TARGET" and msg.group_mlx == 0
    kl = MODEL.kp_n_s2 * MODEL.arm_m * MODEL.rotor_speed_max_rad_s ** 2
    cdw = 2 * MODEL.cd_nm_s2 * MODEL.rotor_speed_max_rad_s ** 2
    assert msg.controls[:4] == pytest.approx([0.01 / kl, 0.02 / kl, -0.003 / cdw, 4.0 / MODEL.thrust_max_n])


@pytest.mark.parametrize("level", ["rates", "attitude", "torque"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_values_never_leave_the_process(level, bad):
    enc = SetpointEncoder(level, Target(), SCALE, TORQUE)
    for c in (cmd(thrust=bad), cmd(moment=(bad, 0, 0)), cmd(att=(0, bad, 0)), cmd(rate=(0, 0, bad))):
        try:
            msg, vals = enc.encode(c)
        except NonFiniteSetpoint:
            continue
        # a field this level does not send may be non-finite; what is sent must be finite
        buf = msg.pack(mavlink2.MAVLink(None))
        back = mavlink2.MAVLink(None).parse_buffer(buf)[0]
        floats = [v for k in back.get_fieldnames() for v in (getattr(back, k) if isinstance(getattr(back, k), list) else [getattr(back, k)]) if isinstance(v, float)]
        assert all(math.isfinite(v) for v in floats)


def test_thrust_is_clipped_to_the_unit_interval():
    enc = SetpointEncoder("rates", Target(), SCALE)
    assert enc.encode(cmd(thrust=1e3))[0].thrust == 1.0
    assert enc.encode(cmd(thrust=-1.0))[0].thrust == 0.0


# --------------------------------------------------------------------------- telemetry -> State

@settings(max_examples=200)
@given(st.floats(-0.8, 0.8), st.floats(-0.8, 0.8), st.floats(-3.1, 3.1),
       st.tuples(*[st.floats(-3, 3)] * 3))
def test_state_from_attitude_and_local_position(roll, pitch, yaw, rates_frd):
    att = mavlink2.MAVLink_attitude_message(0, roll, pitch, yaw, *rates_frd)
    pos = mavlink2.MAVLink_local_position_ned_message(0, 1.0, 2.0, -3.0, 0.1, 0.2, -0.3)
    s = StateBuilder().build(att, pos)
    assert s.pos_w_m == (1.0, -2.0, 3.0) and s.vel_w_m_s == (0.1, -0.2, 0.3)
    assert s.euler_rad[:2] == pytest.approx((roll, -pitch))
    # Euler rates map back to the FLU body rates the autopilot measured
    back = frames.euler_rates_to_body_rates(s.euler_rad, s.euler_rate_rad_s)
    assert frames.flu_to_frd(back) == pytest.approx(rates_frd, abs=1e-9)


def test_yaw_is_unwrapped_across_pi():
    b = StateBuilder()
    pos = mavlink2.MAVLink_local_position_ned_message(0, 0, 0, 0, 0, 0, 0)
    psis = []
    for yaw_ned in (3.0, 3.1, -3.1, -3.0, -2.9):
        psis.append(b.build(mavlink2.MAVLink_attitude_message(0, 0, 0, yaw_ned, 0, 0, 0), pos).euler_rad[2])
    assert all(b - a < 0 for a, b in zip(psis, psis[1:]))  # NWU yaw keeps decreasing
    assert psis[-1] == pytest.approx(-2 * math.pi + 2.9)


def test_flight_csv_starts_with_the_offline_log_fields():
    from quadlink.offline.simulate import LOG_FIELDS
    assert SIM_FIELDS == LOG_FIELDS and FIELDS[:len(LOG_FIELDS)] == LOG_FIELDS


# --------------------------------------------------------------------------- connect failures

def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_bad_urls_are_usage_errors():
    for bad in ("udp:14540", "udpin:localhost", "tcp:host:99999", "bogus", "/dev/ttyUSB0,fast"):
        with pytest.raises(BadUrl):
            parse_url(bad)
    assert parse_url("/dev/ttyACM0,57600").baud == 57600
    assert str(parse_url("udpout:127.0.0.1:14580")) == "udpout:127.0.0.1:14580"


def test_nothing_sending_to_udpin_fails_in_bounded_time_with_a_clear_error():
    port = free_udp_port()
    t0 = time.monotonic()
    with pytest.raises(ConnectError, match="no MAVLink traffic .* nothing is sending"):
        connect(f"udpin:127.0.0.1:{port}", timeout_s=0.5)
    assert time.monotonic() - t0 < 1.5


def test_nothing_listening_at_udpout_says_so():
    port = free_udp_port()
    with pytest.raises(ConnectError, match="nothing listening at 127.0.0.1:%d" % port):
        connect(f"udpout:127.0.0.1:{port}", timeout_s=1.2)


def test_tcp_refused_says_so():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    with pytest.raises(ConnectError, match="connection refused"):
        connect(f"tcp:127.0.0.1:{port}", timeout_s=1.0)


def test_port_in_use_says_so():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    try:
        with pytest.raises(ConnectError, match="already in use"):
            connect(f"udpin:127.0.0.1:{s.getsockname()[1]}", timeout_s=0.5)
    finally:
        s.close()


def test_traffic_without_an_autopilot_heartbeat_is_named():
    port = free_udp_port()
    stop = threading.Event()

    def gcs():
        mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        hb = mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
        while not stop.is_set():
            sock.sendto(hb.pack(mav), ("127.0.0.1", port))
            time.sleep(0.05)
        sock.close()

    th = threading.Thread(target=gcs, daemon=True)
    th.start()
    try:
        with pytest.raises(ConnectError, match="system 255 .* but no autopilot heartbeat"):
            connect(f"udpin:127.0.0.1:{port}", timeout_s=0.6)
    finally:
        stop.set()
        th.join()


def test_garbage_is_not_mavlink():
    port = free_udp_port()
    stop = threading.Event()

    def noise():
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        while not stop.is_set():
            sock.sendto(b"hello, this is not MAVLink\n" * 4, ("127.0.0.1", port))
            time.sleep(0.05)
        sock.close()

    th = threading.Thread(target=noise, daemon=True)
    th.start()
    try:
        with pytest.raises(ConnectError, match="no valid MAVLink 2 frame"):
            connect(f"udpin:127.0.0.1:{port}", timeout_s=0.6)
    finally:
        stop.set()
        th.join()


# --------------------------------------------------------------------------- flights against the fake PX4

class UdpFakePX4:
    """FakePX4 behind a UDP socket on a thread (binds a free port; replies to the last sender)."""

    def __init__(self, **kw):
        self.v = FakePX4(**kw)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.002)
        self.port = self.sock.getsockname()[1]
        self.peer = None
        self.rx = mavlink2.MAVLink(None)
        self.stop = threading.Event()
        self.th = threading.Thread(target=self._run, daemon=True)
        self.mute_until = 0.0  # monotonic time until which no telemetry is sent (a stall)

    def __enter__(self):
        self.th.start()
        return self

    def __exit__(self, *a):
        self.stop.set()
        self.th.join()
        self.sock.close()

    def _send(self, msgs):
        if self.peer is None:
            return
        for m in msgs:
            self.sock.sendto(m.pack(self.v.codec), self.peer)

    def _run(self):
        t0 = time.monotonic()
        while not self.stop.is_set():
            now = time.monotonic() - t0
            try:
                data, addr = self.sock.recvfrom(65536)
                self.peer = addr
                for m in self.rx.parse_buffer(data) or []:
                    self._send(self.v.handle(m, now))
            except socket.timeout:
                pass
            out = self.v.tick(time.monotonic() - t0)
            if time.monotonic() >= self.mute_until:
                self._send(out)


class ConstantController:
    """A stand-in controller: hover thrust, small constant rates; records its calls."""

    def __init__(self):
        self.calls = 0
        self.resets = 0
        self.gains = None

    def reset(self):
        self.resets += 1

    def update(self, state, ref: Reference, dt):
        self.calls += 1
        assert state.is_finite() and math.isfinite(dt)
        return Command(MODEL.mass_kg * MODEL.g_m_s2, (0.0, 0.0, 0.0), (0.0, 0.0, ref.yaw_rad),
                       (0.0, 0.0, 0.01), Diagnostics())


def fake_cfg(port, tmp_path, duration_s=1.0, **kw):
    base = dict(trajectory=Helix(), trajectory_name="helix", model=MODEL,
                link=LinkConfig(url=f"udpout:127.0.0.1:{port}", connect_timeout_s=3.0),
                law=LawConfig(controller="stand-in"),
                mission=MissionConfig(setpoint="rates", rate_hz=100.0, duration_s=duration_s,
                                      takeoff_alt_m=1.0, hold_s=0.2),
                steady_from_s=0.5, log=LogConfig(dir=tmp_path / "log"), controller_obj=ConstantController(),
                handle_signals=False)
    base.update(kw)
    return FlyConfig(**base)


def test_real_time_flight_against_fake_px4_completes_and_logs(tmp_path):
    with UdpFakePX4(params={"MPC_THR_HOVER": 0.25, "COM_OF_LOSS_T": 0.5, "MIS_TAKEOFF_ALT": 1.0}) as v:
        cfg = fake_cfg(v.port, tmp_path)
        res = fly(cfg)
    assert res.outcome is Outcome.COMPLETED, res.events
    assert not res.lockstep and cfg.controller_obj.calls > 50 and cfg.controller_obj.resets == 1
    log = read_csv(tmp_path / "log" / CSV_NAME)
    assert log["t"][0] == pytest.approx(0.0, abs=0.03) and log["t"][-1] == pytest.approx(1.0, abs=0.05)
    # anchored: the reference starts where the vehicle was when offboard began
    assert (log["x_ref"][0], log["y_ref"][0], log["z_ref"][0]) == pytest.approx((0.5, 0.25, 1.0), abs=0.05)
    assert res.metrics["flight"]["loop"]["achieved_hz"] == pytest.approx(100.0, rel=0.1)
    assert any("MPC_THR_HOVER" in t and "from autopilot" in t for _, _, t in res.events)
    # the tlog holds both directions and mavlogdump reads it
    out = subprocess.run([sys.executable, "-m", "pymavlink.tools.mavlogdump", "--types",
                          "SET_ATTITUDE_TARGET,ATTITUDE,COMMAND_ACK", str(tmp_path / "log" / TLOG_NAME)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "SET_ATTITUDE_TARGET" in out.stdout and "ATTITUDE {" in out.stdout and "COMMAND_ACK" in out.stdout


def test_vehicle_going_silent_is_a_lost_link_within_the_loss_timeout(tmp_path):
    with UdpFakePX4(params={"MPC_THR_HOVER": 0.25, "COM_OF_LOSS_T": 0.4, "MIS_TAKEOFF_ALT": 1.0}) as v:
        cfg = fake_cfg(v.port, tmp_path, duration_s=30.0)
        killed = {}

        def notice(text, level):
            if text.startswith("offboard: flying") and not killed:
                def kill():
                    time.sleep(0.3)
                    v.v.silent = True
                    killed["t"] = time.monotonic()
                threading.Thread(target=kill, daemon=True).start()
        cfg.notice = notice
        res = fly(cfg)
        detected = time.monotonic()
    assert res.outcome is Outcome.LINK_LOST and res.exit_code == 4
    assert "no telemetry from the vehicle" in res.reason
    assert detected - killed["t"] < 0.4 + 0.3


def test_stale_telemetry_holds_the_last_setpoint_and_the_flight_goes_on(tmp_path):
    with UdpFakePX4(params={"MPC_THR_HOVER": 0.25, "COM_OF_LOSS_T": 0.5, "MIS_TAKEOFF_ALT": 1.0}) as v:
        cfg = fake_cfg(v.port, tmp_path, duration_s=1.5)

        def notice(text, level):
            if text.startswith("offboard: flying"):
                def stall():
                    time.sleep(0.4)
                    v.mute_until = time.monotonic() + 0.15  # > stale (40 ms), < loss (0.5 s)
                threading.Thread(target=stall, daemon=True).start()
        cfg.notice = notice
        res = fly(cfg)
    assert res.outcome is Outcome.COMPLETED, res.reason
    loop = res.metrics["flight"]["loop"]
    assert 5 <= loop["stale_ticks"] <= 20  # ~ (150 - 40) ms at 100 Hz
    # stale ticks send the last setpoint again and are not logged as control ticks; deadlines
    # a busy machine made the loop skip are counted as misses, not flown
    assert len(res.log["t"]) + loop["stale_ticks"] + loop["deadline_misses"] == pytest.approx(150, abs=10)


def test_offboard_refusal_shows_the_autopilots_reason(tmp_path):
    with UdpFakePX4(params={"MPC_THR_HOVER": 0.25, "COM_OF_LOSS_T": 0.5, "MIS_TAKEOFF_ALT": 1.0},
                    refuse_offboard="Offboard denied: geofence") as v:
        res = fly(fake_cfg(v.port, tmp_path))
    assert res.outcome is Outcome.REFUSED and res.exit_code == 5
    assert "geofence" in res.reason and "DENIED" in res.reason
    assert not v.v.armed and v.v.alt == 0.0
