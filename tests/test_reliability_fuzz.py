"""Hostile and malformed MAVLink input, on both receive paths.

Vehicle: real UDP datagrams into the bundled vehicle's API link (`UdpLink.receive`, then
`SimVehicle.handle`, exactly what `VehicleServer.run` does with them). Companion: datagrams
through `quadlink.mavlink.link.Link.receive` (fed from an in-memory listening transport, each
datagram from a random source address: the vehicle's or anyone else's) into
`quadlink.companion.mission.Mission.handle`. Either side must not raise, must not stall, and must not
change state (armed, mode, parameters, the applied setpoint, the mission's phase); every
rejection must show in a counter.

Run longer (the default is a bounded CI run):

    QUADLINK_FUZZ_EXAMPLES=20000 python -m pytest tests/test_reliability_fuzz.py
    python -m pytest tests/test_reliability_fuzz.py --hypothesis-seed=1234   # reproduce a run
"""
from __future__ import annotations

import math
import os
import socket
import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from quadlink.mavlink.link import Link, UdpTransport
from quadlink.companion.mission import PX4, Mission, MissionConfig, Phase, Send, SetpointMode, Target

from test_fly_support import free_udp_port

EXAMPLES = int(os.environ.get("QUADLINK_FUZZ_EXAMPLES", "150"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

BAD_FLOATS = (math.nan, math.inf, -math.inf, 1e30, -1e30, 3.4e38, -3.4e38, 1e10, -1e10)
bad_float = st.sampled_from(BAD_FLOATS)

_ATTACKER = mavlink2.MAVLink(None, srcSystem=245, srcComponent=191)


def frame(msg, codec=_ATTACKER) -> bytes:
    buf = msg.pack(codec, force_mavlink1=False)
    codec.seq = (codec.seq + 1) % 256
    return buf


def frame_v1(msg) -> bytes:
    codec = mavlink2.MAVLink(None, srcSystem=245, srcComponent=191)
    return msg.pack(codec, force_mavlink1=True)


def valid_traffic() -> list[bytes]:
    """A few well-formed, harmless frames to mutate (bit flips, truncation, wrong CRC)."""
    return [frame(m) for m in (
        mavlink2.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3),
        mavlink2.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
        mavlink2.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, 0.5),
        mavlink2.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 2.0, 9),
        mavlink2.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0, 0, 0, -5, 0, 0, 0, 0, 0, 0, 0, 0),
    )]


VALID = valid_traffic()


@st.composite
def mutated(draw):
    f = bytearray(draw(st.sampled_from(VALID)))
    how = draw(st.sampled_from(("flip", "truncate", "crc", "splice")))
    if how == "flip":
        for _ in range(draw(st.integers(1, 8))):
            i = draw(st.integers(0, len(f) - 1))
            f[i] ^= 1 << draw(st.integers(0, 7))
        return bytes(f)
    if how == "truncate":
        return bytes(f[:draw(st.integers(0, len(f) - 1))])
    if how == "crc":
        # Wrong CRC: the payload (the arm command, etc.) intact, the checksum off by a nonzero value.
        crc = struct.unpack_from("<H", f, len(f) - 2)[0]
        struct.pack_into("<H", f, len(f) - 2, crc ^ draw(st.integers(1, 0xFFFF)))
        return bytes(f)
    f[-1] ^= 0x5A                 # splice: a frame with a wrong CRC, junk, a truncated frame
    return bytes(f) + draw(st.binary(max_size=40)) + bytes(draw(st.sampled_from(VALID)))[:draw(st.integers(0, 20))]


@st.composite
def unknown_id(draw):
    """A MAVLink 2 frame with a correct layout but a message id no dialect here knows (the CRC
    cannot be computed without the CRC_EXTRA, so it is random)."""
    known = set(mavlink2.mavlink_map)
    mid = draw(st.integers(0, 0xFFFFFF).filter(lambda i: i not in known))
    payload = draw(st.binary(min_size=1, max_size=60))
    hdr = struct.pack("<BBBBBBB", 0xFD, len(payload), 0, 0, 0, 245, 191) + mid.to_bytes(3, "little")
    return hdr + payload + draw(st.binary(min_size=2, max_size=2))


def floats_all_bad(draw, n):
    return [draw(bad_float) for _ in range(n)]


@st.composite
def hostile_setpoint(draw):
    """A correctly framed setpoint whose every float field is NaN, infinite or absurd, with any
    type_mask: whatever the mask selects, something selected is bad, so it must be refused."""
    kind = draw(st.sampled_from(("att", "pos", "act")))
    mask = draw(st.integers(0, 0xFFFF))
    f = lambda n: floats_all_bad(draw, n)  # noqa: E731
    if kind == "att":
        q, r, t = f(4), f(3), f(1)[0]
        return mavlink2.MAVLink_set_attitude_target_message(0, 1, 1, mask & 0xFF, q, *r, t)
    if kind == "pos":
        v = f(11)
        return mavlink2.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, mask, *v)
    return mavlink2.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, f(8))


@st.composite
def hostile_command(draw):
    """Commands and parameter writes whose every float is NaN, infinite or absurd."""
    kind = draw(st.sampled_from(("long", "int", "param")))
    p = floats_all_bad(draw, 7)
    cmd = draw(st.sampled_from((400, 176, 22, 20, 192, 246, 511, 512)))
    if cmd == 22 and p[6] != p[6]:
        # NAV_TAKEOFF with param7 = NaN is a valid request (PX4: "take off to MIS_TAKEOFF_ALT"),
        # not a hostile one: an infinite altitude is the absurd case
        p = (*p[:6], math.inf)
    if kind == "long":
        return mavlink2.MAVLink_command_long_message(1, 1, cmd, 0, *p)
    if kind == "int":
        return mavlink2.MAVLink_command_int_message(1, 1, 0, cmd, 0, 0, *p[:4], 0x7FFFFFFF, 0x7FFFFFFF, p[6])
    name = draw(st.sampled_from((b"COM_OF_LOSS_T", b"QL_SP_RATE_MAX", b"MPC_THR_HOVER", b"QL_LOCKSTEP_HZ",
                                 b"NO_SUCH_PARAM", b"MC_ROLLRATE_P")))
    return mavlink2.MAVLink_param_set_message(1, 1, name, p[0], 9)


@st.composite
def misaddressed(draw):
    """Perfectly valid commands and setpoints, addressed to another system or component."""
    sysid, compid = draw(st.sampled_from(((2, 1), (1, 2), (255, 0), (2, 0), (1, 190))))
    which = draw(st.sampled_from(("arm", "mode", "param", "sp", "takeoff")))
    if which == "arm":
        return mavlink2.MAVLink_command_long_message(sysid, compid, 400, 0, 1, 21196, 0, 0, 0, 0, 0)
    if which == "mode":
        return mavlink2.MAVLink_command_long_message(sysid, compid, 176, 0, 1, 6, 0, 0, 0, 0, 0)
    if which == "takeoff":
        return mavlink2.MAVLink_command_long_message(sysid, compid, 22, 0, 0, 0, 0, 0, 0, 0, math.nan)
    if which == "param":
        return mavlink2.MAVLink_param_set_message(sysid, compid, b"COM_OF_LOSS_T", 7.0, 9)
    return mavlink2.MAVLink_set_attitude_target_message(0, sysid, compid, 128, [1, 0, 0, 0], 0.1, 0, 0, 0.6)


datagram = st.one_of(
    st.binary(max_size=300),                                           # random bytes
    mutated(),                                                          # broken valid frames
    unknown_id(),
    hostile_setpoint().map(frame), hostile_command().map(frame),        # MAVLink 2, bad values
    hostile_setpoint().map(frame_v1), hostile_command().map(frame_v1),  # the same as MAVLink 1
    misaddressed().map(frame),
    st.integers(1400, 65507).map(lambda n: bytes([0xFD]) + os.urandom(n - 1)),   # oversize
)


# --------------------------------------------------------------------------- the vehicle

@pytest.fixture(scope="module")
def vehicle():
    from quadlink.cli.sim import make_server
    dead = free_udp_port()
    server = make_server(None, "nominal", lockstep=False, api_bind_port=0, gcs_bind_port=0,
                         api_remote_port=dead, gcs_remote_port=dead)   # not started: we drive it
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sender.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
    yield server, sender
    sender.close()
    server.close()


def vehicle_state(veh):
    ap = veh.ap
    return (ap.armed, ap.mode, ap.failsafe, dict(ap.params), ap._offboard_demand, ap._last_sp_t,
            ap._target, ap._takeoff_alt_up, ap.reboot_requested, veh.state.x)


def rejections(server):
    ap, link = server.vehicle.ap.stats, server.links["api"].stats
    return (link.bad_frames + ap.ignored_messages + ap.setpoints_rejected + ap.commands
            + ap.not_for_us + ap.statustexts)


def deliver(server, sender, data: bytes) -> list:
    """Send one datagram to the API link and handle what it decodes, as VehicleServer.run does."""
    link = server.links["api"]
    rx0 = link.stats.rx_datagrams
    sender.sendto(data, ("127.0.0.1", link.port))
    out = []
    for _ in range(200):          # the datagram is on loopback: it arrives within microseconds
        out += link.receive()
        if link.stats.rx_datagrams > rx0:
            break
    assert link.stats.rx_datagrams == rx0 + 1, "datagram never arrived"
    for m in out:
        server.vehicle.handle(m, "api")
    server.vehicle.drain()        # replies are not sent anywhere
    return out


@FUZZ
@given(data=datagram)
def test_vehicle_survives_hostile_datagrams_without_changing_state(vehicle, data):
    server, sender = vehicle
    veh = server.vehicle
    before = vehicle_state(veh)
    seen0 = rejections(server)
    errors0 = veh.handler_errors
    msgs = deliver(server, sender, data)
    assert veh.handler_errors == errors0, veh.last_error
    assert vehicle_state(veh) == before
    # whatever arrived left a trace: a bad frame, an ignored message, a rejected setpoint, a
    # refused (acknowledged) command, a not-for-us count, or a STATUSTEXT
    if data:
        assert rejections(server) > seen0
    veh.advance(4)                # and it still flies its loop afterwards
    assert not veh.state.crash_reason


def test_vehicle_rejections_are_visible_on_the_status_line_and_in_sys_status(vehicle):
    server, sender = vehicle
    veh = server.vehicle
    for m in (mavlink2.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0], math.nan, 0, 0, 0.5),
              mavlink2.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [0, 0, 0, math.inf, 0, 0, 0, 0])):
        deliver(server, sender, frame(m))
    line = veh.ap.status_line()
    assert f"/{veh.ap.stats.setpoints_rejected}" in line and veh.ap.stats.setpoints_rejected >= 2
    deliver(server, sender, frame(mavlink2.MAVLink_command_long_message(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)))
    assert veh.ap.stats.not_for_us >= 1


def test_a_setpoint_out_of_range_is_refused_not_clamped(vehicle):
    server, sender = vehicle
    veh = server.vehicle
    ap = veh.ap
    rej0, ok0 = ap.stats.setpoints_rejected, ap.stats.setpoints_accepted
    demand0 = ap._offboard_demand
    for m in (mavlink2.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, 1.0001),
              mavlink2.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0], 50.0, 0, 0, 0.5),
              mavlink2.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [1.5, 0, 0, 0.5, 0, 0, 0, 0]),
              mavlink2.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0b110111111000, 0, 0, -20000,
                                                                     0, 0, 0, 0, 0, 0, 0, 0)):
        deliver(server, sender, frame(m))
    assert ap.stats.setpoints_rejected == rej0 + 4 and ap.stats.setpoints_accepted == ok0
    assert ap._offboard_demand is demand0


def test_vehicle_takeoff_to_an_absurd_altitude_is_refused(vehicle):
    server, sender = vehicle
    ap = server.vehicle.ap
    mode0 = ap.mode
    for alt in (math.inf, -math.inf, 1e30, 1e6):
        deliver(server, sender, frame(mavlink2.MAVLink_command_long_message(1, 1, 22, 0, 0, 0, 0, 0, 0, 0, alt)))
        assert ap.mode is mode0 and math.isnan(ap._takeoff_alt_up), alt


def test_vehicle_drains_a_burst_of_junk_in_bounded_time(vehicle):
    import time
    server, sender = vehicle
    link = server.links["api"]
    rx0, bad0 = link.stats.rx_datagrams, link.stats.bad_frames
    t0 = time.monotonic()
    for _ in range(20):                        # 20 bursts of 100 (the socket buffer holds them)
        for _ in range(100):
            sender.sendto(os.urandom(200), ("127.0.0.1", link.port))
        assert link.receive() == []
    dt = time.monotonic() - t0
    assert link.stats.rx_datagrams - rx0 == 2000 and link.stats.bad_frames - bad0 >= 2000
    assert dt < 2.0, dt


# --------------------------------------------------------------------------- the companion

class QueueTransport(UdpTransport):
    """In-memory datagrams for `Link.receive`: a listening UdpTransport (udpin, several
    senders possible) without a socket; `inbox` holds (datagram, source address)."""

    def __init__(self):
        from quadlink.mavlink.link import Endpoint
        self.endpoint = Endpoint("udpin", "127.0.0.1", 14540)
        self._peer = None
        self.inbox: list[tuple[bytes, tuple[str, int]]] = []
        self.sent: list[bytes] = []

    def fileno(self):
        return -1

    def send(self, data):
        self.sent.append(data)

    def recvfrom(self):
        return self.inbox.pop(0) if self.inbox else (b"", None)

    def close(self):
        pass


_VEHICLE = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
_VEHICLE_ADDR = ("127.0.0.1", 14580)
_PX4_LOITER = (4 << 16) | (3 << 24)

# Where a datagram comes from: the vehicle's own address, or anyone else on the network.
foreign_address = st.tuples(st.sampled_from(("127.0.0.1", "127.0.0.2", "10.0.0.7", "192.168.1.20")),
                            st.integers(1, 65535)).filter(lambda a: a != _VEHICLE_ADDR)
source_address = st.one_of(st.just(_VEHICLE_ADDR), foreign_address)


# what a companion in preflight may send: requests, never an order
_ASKING = {"PARAM_REQUEST_READ", "PARAM_REQUEST_LIST", "HEARTBEAT", "TIMESYNC"}
_ASKING_COMMANDS = {mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAV_CMD_REQUEST_MESSAGE,
                    mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES}


def companion():
    link = Link(QueueTransport())
    ms = Mission(PX4, MissionConfig(), Target(1, 1))
    hb = mavlink2.MAVLink_heartbeat_message(2, 12, 157, _PX4_LOITER, 3, 3)
    link.transport.inbox.append((frame(hb, _VEHICLE), _VEHICLE_ADDR))
    for m in link.receive():
        ms.handle(m, 0.0)
    assert link.transport.peer == _VEHICLE_ADDR
    return link, ms


def mission_state(ms):
    return (ms.phase, ms.outcome, {k: v.value for k, v in ms.params.items()}, ms.tel.heartbeat_count,
            ms.tel.armed, ms._cmd_done.copy(), ms._cmd_failed.copy())


def dropped(link) -> int:
    b = link.binding.stats()
    return link.stats.bad_frames + b.dropped_source + b.dropped_system


@FUZZ
@given(data=datagram, source=source_address)
def test_companion_survives_hostile_datagrams_without_changing_state(data, source):
    link, ms = companion()
    before = mission_state(ms)
    seen0, rx0 = dropped(link), link.stats.rx_msgs
    link.transport.inbox.append((data, source))
    msgs = link.receive()
    for m in msgs:
        ms.handle(m, 0.1)
        ms.tick(0.1)
    # Everything in `datagram` is sent as system 245 (or is garbage): nothing comes from the vehicle.
    assert mission_state(ms) == before
    assert link.transport.peer == _VEHICLE_ADDR      # replies still go to the vehicle
    # ... and each datagram shows: counted bad, or dropped (another address, another system).
    assert dropped(link) > seen0 or not data
    assert link.stats.rx_msgs == rx0


@st.composite
def spoofed_vehicle_frame(draw):
    """Frames that claim to be the vehicle (no signing: anyone can) with absurd content."""
    f = lambda n: floats_all_bad(draw, n)  # noqa: E731
    which = draw(st.sampled_from(("att", "pos", "ack", "param", "text", "hb")))
    if which == "att":
        return mavlink2.MAVLink_attitude_message(draw(st.integers(0, 2**32 - 1)), *f(6))
    if which == "pos":
        return mavlink2.MAVLink_local_position_ned_message(draw(st.integers(0, 2**32 - 1)), *f(6))
    if which == "ack":
        return mavlink2.MAVLink_command_ack_message(draw(st.integers(0, 65535)), draw(st.integers(0, 255)),
                                                    draw(st.integers(0, 255)), draw(st.integers(-2**31, 2**31 - 1)),
                                                    245, 191)
    if which == "param":
        return mavlink2.MAVLink_param_value_message(draw(st.binary(max_size=16)), f(1)[0], 9,
                                                    draw(st.integers(0, 65535)), draw(st.integers(0, 65535)))
    if which == "text":
        return mavlink2.MAVLink_statustext_message(draw(st.integers(0, 255)), draw(st.binary(max_size=50)),
                                                   draw(st.integers(0, 65535)), draw(st.integers(0, 255)))
    return mavlink2.MAVLink_heartbeat_message(draw(st.integers(0, 255)), draw(st.integers(0, 255)),
                                              draw(st.integers(0, 255)), draw(st.integers(0, 2**32 - 1)),
                                              draw(st.integers(0, 255)), 3)


@FUZZ
@given(msgs=st.lists(spoofed_vehicle_frame(), min_size=1, max_size=8),
       sources=st.lists(source_address, min_size=8, max_size=8))
def test_companion_mission_never_raises_on_absurd_vehicle_messages(msgs, sources):
    """The vehicle's own address may say anything (unsigned): NaN attitude, acks for commands
    never sent, parameters with garbage names, critical heartbeats. In preflight, with none of
    the parameters it reads served, the mission must stay there and only ask: no arm, take-off,
    mode change, parameter write or setpoint, and no outcome decided on such input."""
    link, ms = companion()
    link.transport.inbox.extend((frame(m, _VEHICLE), a) for m, a in zip(msgs, sources))
    out = []
    for m in link.receive():
        out += ms.handle(m, 0.2)
    out += ms.tick(0.3)
    assert ms.phase is Phase.PREFLIGHT and ms.outcome is None, (ms.phase, ms.outcome, ms.history)
    assert ms.setpoints is SetpointMode.NONE
    sent = [a.msg for a in out if isinstance(a, Send)]
    assert sent, "preflight asks for the parameters and streams it needs"
    for msg in sent:
        kind = msg.get_type()
        assert kind in _ASKING or (kind == "COMMAND_LONG" and msg.command in _ASKING_COMMANDS), \
            (kind, getattr(msg, "command", None))
    assert link.transport.peer == _VEHICLE_ADDR


@FUZZ
@given(msgs=st.lists(spoofed_vehicle_frame(), min_size=1, max_size=8),
       sources=st.lists(foreign_address, min_size=8, max_size=8))
def test_companion_believes_nothing_claiming_to_be_the_vehicle_from_another_address(msgs, sources):
    link, ms = companion()
    before = mission_state(ms)
    src0 = link.binding.stats().dropped_source
    link.transport.inbox.extend((frame(m, _VEHICLE), a) for m, a in zip(msgs, sources))
    assert link.receive() == []
    assert mission_state(ms) == before and link.transport.peer == _VEHICLE_ADDR
    assert link.binding.stats().dropped_source == src0 + len(msgs)
