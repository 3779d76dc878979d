"""The companion's link binds to the vehicle it identified (quadlink.mavlink.binding).

Sans-I/O: `SourceBinding` fed decoded messages, source addresses and `now`. Then the real
thing: `Link` on a listening UDP socket (udpin) on 127.0.0.1 with a vehicle socket and a
spoofer socket sending real pymavlink frames, and `connect()` against a spoofer that speaks
first.
"""
from __future__ import annotations

import os
import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from quadlink.mavlink.binding import SourceBinding
from quadlink.mavlink.link import Endpoint, Link, UdpTransport, connect
from quadlink.mavlink.signing import enable_signing

VEH = ("127.0.0.1", 14580)
SPOOF = ("127.0.0.1", 40000)
NEW = ("127.0.0.1", 14581)
_CODEC = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)


def hb(sysid=1, mav_type=mavlink2.MAV_TYPE_QUADROTOR, autopilot=mavlink2.MAV_AUTOPILOT_PX4):
    m = mavlink2.MAVLink_heartbeat_message(mav_type, autopilot, 0, 0, mavlink2.MAV_STATE_STANDBY, 3)
    codec = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    return codec.decode(bytearray(m.pack(codec)))


def att(sysid=1, t_ms=1000):
    m = mavlink2.MAVLink_attitude_message(t_ms, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0)
    codec = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    return codec.decode(bytearray(m.pack(codec)))


# --------------------------------------------------------------------------- sans-I/O

def test_nothing_is_believed_before_a_valid_autopilot_heartbeat():
    b = SourceBinding(1)
    assert b.admit(VEH, [(att(), False)], 0.0) == []
    gcs = hb(255, mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID)
    assert b.admit(VEH, [(gcs, False), (hb(2), False)], 0.1) == []     # a GCS, another system
    assert not b.bound and b.stats().before_bind == 3 and set(b.heard) == {255, 2}
    h, a = hb(1), att()
    assert b.admit(VEH, [(a, False), (h, False)], 0.2) == [a, h]   # the whole binding datagram
    assert (b.source, b.sysid, b.heartbeat) == (VEH, 1, h)


def test_binds_to_the_first_heartbeat_and_drops_other_addresses_and_systems():
    b = SourceBinding()
    a, h = att(), hb(1)
    assert b.admit(VEH, [(h, False), (a, False)], 0.0) == [h, a]
    assert (b.source, b.sysid) == (VEH, 1)
    assert b.admit(SPOOF, [(hb(1), False), (att(), False)], 0.5) == []   # the vehicle talks
    assert b.admit(VEH, [(att(2), False), (a, False)], 0.6) == [a]
    s = b.stats()
    assert (s.dropped_source, s.dropped_system, s.moves) == (2, 1, 0)
    texts = [t for t, _ in b.notices]
    assert any("bound to system 1 at 127.0.0.1:14580" in t for t in texts)
    assert any("ignoring a heartbeat of the vehicle's system from 127.0.0.1:40000" in t for t in texts)


def test_with_a_key_only_a_signed_heartbeat_binds():
    b = SourceBinding(1, need_signed=True)
    assert b.admit(SPOOF, [(hb(1), False)], 0.0) == []       # allow-listed unsigned: no
    assert not b.bound and "unsigned" in b.heard[1]
    h = hb(1)
    assert b.admit(VEH, [(h, True)], 0.1) == [h] and b.source == VEH


def test_a_move_needs_the_old_address_quiet_and_a_valid_heartbeat_from_the_new_one():
    b = SourceBinding(1, need_signed=True, move_quiet_s=1.0)
    b.admit(VEH, [(hb(1), True)], 0.0)
    b.admit(VEH, [(att(), True)], 0.5)
    assert b.admit(NEW, [(hb(1), True)], 1.2) == []          # the vehicle spoke 0.7 s ago
    assert b.admit(NEW, [(hb(1), False)], 5.0) == []         # unsigned: never
    assert b.admit(NEW, [(hb(2), True)], 5.0) == []          # another system: never
    assert b.admit(NEW, [(att(), None)], 5.0) == []          # not a heartbeat
    assert b.source == VEH and b.stats().moves == 0
    h = hb(1)
    # A frame of the moving datagram read before the address was trusted is not believed.
    assert b.admit(NEW, [(h, True), (att(), None)], 5.0) == [h]
    assert b.source == NEW and b.stats().moves == 1
    assert any("moved from 127.0.0.1:14580 to 127.0.0.1:14581" in t for t, lv in b.notices if lv == "warn")
    assert b.admit(VEH, [(att(), True)], 5.1) == []          # the old address is now foreign


def test_without_a_key_a_heartbeat_from_elsewhere_moves_only_after_quiet():
    b = SourceBinding(1, move_quiet_s=1.0)
    b.admit(VEH, [(hb(1), False)], 0.0)
    for k in range(50):                                       # a spoofer while the vehicle talks
        b.admit(VEH, [(att(), False)], 0.02 * k)
        assert b.admit(SPOOF, [(hb(1), False)], 0.02 * k + 0.01) == []
    assert b.source == VEH and b.stats().dropped_source == 50


def test_only_heartbeats_from_a_foreign_address_are_worth_a_signature_check():
    b = SourceBinding(1)
    assert b.checks(SPOOF, hb(1)) and not b.checks(SPOOF, att())     # unbound
    b.admit(VEH, [(hb(1), False)], 0.0)
    assert b.checks(VEH, att()) and not b.checks(SPOOF, att()) and b.checks(SPOOF, hb(1))


def test_point_to_point_links_filter_systems_only():
    b = SourceBinding(None)
    assert b.checks(None, att())                                  # every frame is checked
    early = att(2)
    assert b.admit(None, [(early, False)], 0.0) == [early]       # only the peer can be talking
    h, a = hb(1), att()
    assert b.admit(None, [(a, False), (h, False)], 0.0) == [a, h]
    assert b.admit(None, [(a, False), (att(3), False)], 0.1) == [a]
    assert b.stats().dropped_system == 1 and b.stats().dropped_source == 0


def test_point_to_point_with_a_key_believes_only_checked_frames_before_the_heartbeat():
    # The signature check runs on every frame of a point-to-point link; the policy drops the
    # unsigned ones before the binding sees them, and nothing unchecked is ever believed.
    b = SourceBinding(None, need_signed=True)
    a = att()
    assert b.admit(None, [(a, True), (att(), None)], 0.0) == [a]


def test_foreign_senders_are_noted_a_few_times_then_only_counted():
    b = SourceBinding(1)
    b.admit(VEH, [(hb(1), False)], 0.0)
    for port in range(41000, 41100):
        b.admit(("127.0.0.1", port), [(att(), None)], 0.0)
    warns = [t for t, lv in b.notices if lv == "warn"]
    assert len(warns) == 4 and "only counted" in warns[-1]
    assert b.stats().dropped_source == 100


# --------------------------------------------------------------------------- real sockets

def udp():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.5)
    return s


def listening_link(**kw):
    probe = udp()
    port = probe.getsockname()[1]
    probe.close()
    return Link(UdpTransport(Endpoint("udpin", "127.0.0.1", port)), **kw), port


def pump(link, until, timeout_s=1.0):
    out = []
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end and not until(out):
        link.wait(0.02)
        out += link.receive()
    return out


def pack(msg, codec):
    return msg.pack(codec)


def heartbeat_msg():
    return mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4,
                                              157, 6 << 16, mavlink2.MAV_STATE_ACTIVE, 3)


def test_udpin_replies_go_to_the_vehicle_whoever_sends_last():
    link, port = listening_link(target_sysid=1)
    vehicle, spoofer = udp(), udp()
    v_codec, s_codec = (mavlink2.MAVLink(None, srcSystem=1, srcComponent=1) for _ in range(2))
    try:
        vehicle.sendto(pack(heartbeat_msg(), v_codec), ("127.0.0.1", port))
        pump(link, lambda out: link.binding.bound)
        assert link.transport.peer == vehicle.getsockname()
        for k in range(20):                   # the spoofer sends last, many times
            spoofer.sendto(pack(heartbeat_msg(), s_codec), ("127.0.0.1", port))
            spoofer.sendto(pack(mavlink2.MAVLink_attitude_message(5000 + k, 1.0, 1.0, 0, 0, 0, 0), s_codec),
                           ("127.0.0.1", port))
        got = pump(link, lambda out: link.binding.stats().dropped_source >= 40)
        assert got == [] and link.binding.stats().dropped_source == 40
        link.send(mavlink2.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
        assert vehicle.recv(300)[0] == 0xFD
        spoofer.settimeout(0.2)
        with pytest.raises(socket.timeout):
            spoofer.recv(300)
        assert link.drops()["dropped_source"] == 40 and link.drops()["bound_to"] == list(vehicle.getsockname())
    finally:
        link.close()
        vehicle.close()
        spoofer.close()


def test_connect_with_a_key_ignores_a_spoofer_that_speaks_first_and_follows_a_signed_move():
    key = os.urandom(32)
    link = None
    vehicle, spoofer, moved = udp(), udp(), udp()
    s_codec = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    v_codec = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    enable_signing(v_codec, key, link_id=0)
    probe = udp()
    port = probe.getsockname()[1]
    probe.close()
    import threading
    stop = threading.Event()

    def traffic():
        k = 0
        while not stop.is_set():
            spoofer.sendto(pack(heartbeat_msg(), s_codec), ("127.0.0.1", port))   # unsigned
            if k >= 5:
                vehicle.sendto(pack(heartbeat_msg(), v_codec), ("127.0.0.1", port))
            k += 1
            time.sleep(0.02)

    th = threading.Thread(target=traffic, daemon=True)
    th.start()
    try:
        link, ident, seen = connect(f"udpin:127.0.0.1:{port}", timeout_s=3.0, signing_key=key)
        assert link.transport.peer == vehicle.getsockname() and ident.sysid == 1
        stop.set()
        th.join()
        link.binding.move_quiet_s = 0.3
        time.sleep(0.35)                      # the vehicle falls quiet (restarted) ...
        moved.sendto(pack(heartbeat_msg(), v_codec), ("127.0.0.1", port))   # ... and is back elsewhere
        pump(link, lambda out: link.binding.stats().moves == 1)
        assert link.transport.peer == moved.getsockname()
        assert any("moved from" in t for t, _ in link.pop_notices())
    finally:
        stop.set()
        if link is not None:
            link.close()
        for s in (vehicle, spoofer, moved):
            s.close()


def test_connect_with_a_key_and_only_unsigned_heartbeats_names_the_key():
    from quadlink.mavlink.link import ConnectError
    spoofer = udp()
    probe = udp()
    port = probe.getsockname()[1]
    probe.close()
    import threading
    stop = threading.Event()
    codec = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)

    def send():
        while not stop.is_set():
            spoofer.sendto(pack(heartbeat_msg(), codec), ("127.0.0.1", port))
            time.sleep(0.05)

    th = threading.Thread(target=send, daemon=True)
    th.start()
    try:
        with pytest.raises(ConnectError, match="--signing-key"):
            connect(f"udpin:127.0.0.1:{port}", timeout_s=0.6, signing_key=os.urandom(32))
    finally:
        stop.set()
        th.join()
        spoofer.close()


# --------------------------------------------------------------------------- property

from hypothesis import given, settings, strategies as st  # noqa: E402

ADDRS = [VEH, SPOOF, NEW, ("127.0.0.9", 14580)]
_FRAMES = {
    "hb1": lambda: hb(1), "hb2": lambda: hb(2), "att1": lambda: att(1), "att2": lambda: att(2),
    "gcs": lambda: hb(255, mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID),
}
datagram = st.tuples(
    st.sampled_from(ADDRS),
    st.lists(st.tuples(st.sampled_from(sorted(_FRAMES)), st.sampled_from([True, False, None])),
             min_size=1, max_size=4),
    st.floats(0.0, 0.8))


@settings(max_examples=300, deadline=None)
@given(need_signed=st.booleans(), target=st.sampled_from([None, 1]),
       datagrams=st.lists(datagram, min_size=1, max_size=30))
def test_only_the_bound_vehicle_is_believed_and_it_moves_only_by_the_rule(need_signed, target, datagrams):
    b = SourceBinding(target, need_signed=need_signed, move_quiet_s=1.0)
    now, last_believed, total, believed_n = 0.0, None, 0, 0
    for source, spec, dt in datagrams:
        now += dt
        frames = [(_FRAMES[name](), signed) for name, signed in spec]
        before = (b.source, b.sysid)
        out = b.admit(source, frames, now)
        total += len(frames)
        believed_n += len(out)
        valid_hb = [m for m, s in frames if m.get_type() == "HEARTBEAT" and s is not None
                    and m.type != mavlink2.MAV_TYPE_GCS and (s or not need_signed)]
        if before[1] is None:
            if b.sysid is not None:       # bound now: by a valid heartbeat of the target
                assert b.source == source
                assert any(target is None or m.get_srcSystem() == target for m in valid_hb)
        elif b.source != before[0]:       # moved: quiet, then a valid heartbeat of the system
            assert b.source == source and b.sysid == before[1]
            assert last_believed is not None and now - last_believed >= 1.0
            assert any(m.get_srcSystem() == before[1] for m in valid_hb)
        for m in out:                     # believed: the bound system, from the bound address
            assert source == b.source and m.get_srcSystem() == b.sysid
        assert all(s is not None for m, s in frames if any(m is o for o in out))
        if out:
            last_believed = now
    st_ = b.stats()
    assert st_.dropped_source + st_.dropped_system + st_.before_bind + believed_n == total


def test_udpout_with_a_key_checks_every_frame_before_and_after_identification():
    key = os.urandom(32)
    vehicle = udp()
    link = Link(UdpTransport(Endpoint("udpout", "127.0.0.1", vehicle.getsockname()[1])))
    link.set_signing_key(key)
    signed = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    enable_signing(signed, key, link_id=0)
    unsigned = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    try:
        link.send(mavlink2.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
        _, addr = vehicle.recvfrom(300)                      # where the link listens
        spoofed = mavlink2.MAVLink_attitude_message(1, 1.0, 0, 0, 0, 0, 0)
        vehicle.sendto(pack(spoofed, unsigned), addr)        # before the heartbeat
        vehicle.sendto(pack(heartbeat_msg(), signed), addr)
        vehicle.sendto(pack(spoofed, unsigned), addr)        # after it
        genuine = mavlink2.MAVLink_attitude_message(2, 0.1, 0, 0, 0, 0, 0)
        vehicle.sendto(pack(genuine, signed), addr)
        got = pump(link, lambda out: len(out) >= 2)
        assert [m.get_type() for m in got] == ["HEARTBEAT", "ATTITUDE"] and got[1].time_boot_ms == 2
        assert link.drops()["dropped_signature"] == 2
    finally:
        link.close()
        vehicle.close()


def test_fly_json_carries_the_link_counters_even_without_metrics():
    """`quadlink fly --json` for a flight that never tracked (no metrics): the counters are
    still there."""
    import argparse
    import io
    import json
    from quadlink.cli.fly import report
    from quadlink.companion.flyconfig import FlightResult
    from quadlink.companion.outcome import Outcome
    link = {"dropped_source": 7, "dropped_signature": 1, "dropped_system": 0}
    res = FlightResult(Outcome.REFUSED, "refused", None, None, None, False, {"ticks": 0}, [], link)
    cfg = argparse.Namespace(law=argparse.Namespace(controller="absmc-ext"), scenario=None, trajectory_name="helix")
    out = io.StringIO()
    report(res, cfg, argparse.Namespace(json=True, plot=False), out=out)
    assert json.loads(out.getvalue())["flight"]["link"] == link
