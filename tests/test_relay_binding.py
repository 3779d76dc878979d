"""The relay's companion side is bound to the companion (quadlink.mavlink.binding.DatagramGate):
strangers are ignored and counted, and a move is followed only after the companion fell quiet
and a valid (with a key: signed) heartbeat arrives from the new address. Real UDP on
127.0.0.1, real pymavlink frames; the gate itself sans-I/O."""
import os
import re
import signal
import time

from pymavlink.dialects.v20 import common as mavlink2

from quadlink.mavlink.binding import DatagramGate
from quadlink.mavlink.relay import Relay, RelayConfig
from quadlink.mavlink.signing import enable_signing

from test_relay import LOOPBACK, _cli, drain, ends, run_cli, udp  # noqa: F401 (ends: a fixture)


def companion_heartbeat(codec=None) -> bytes:
    codec = codec or mavlink2.MAVLink(None, srcSystem=245, srcComponent=191)
    return mavlink2.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3).pack(codec)


def test_forwards_both_ways_and_follows_the_companion_only_after_it_fell_quiet(ends):
    companion, vehicle = ends
    other = udp()
    relay = Relay(RelayConfig.symmetric((LOOPBACK, 0), vehicle.getsockname(), seed=7, move_quiet_s=0.3))
    with relay:
        companion.sendto(b"hello vehicle", relay.listen_address)
        data, side = vehicle.recvfrom(100)
        assert data == b"hello vehicle" and side == relay.vehicle_side_address
        vehicle.sendto(b"hello companion", side)
        assert companion.recv(100) == b"hello companion"
        other.sendto(b"new companion", relay.listen_address)       # a stranger speaks
        other.sendto(companion_heartbeat(), relay.listen_address)   # ... even a heartbeat
        vehicle.sendto(b"still to the first", side)
        assert companion.recv(100) == b"still to the first"
        assert drain(vehicle, 0.1) == [] and drain(other, 0.05) == []
        time.sleep(0.35)                                            # the companion falls quiet
        other.sendto(b"no heartbeat", relay.listen_address)         # not enough
        other.sendto(companion_heartbeat(), relay.listen_address)   # a new port, a heartbeat
        assert vehicle.recv(100) == companion_heartbeat()
        vehicle.sendto(b"to the new one", side)
        assert other.recv(100) == b"to the new one"
        assert any("moved" in t for t, _ in relay.pop_notices())
        stats = relay.stop()
    assert stats.companion == other.getsockname() and stats.companion_moves == 1
    other.close()
    assert (stats.to_vehicle.received, stats.to_vehicle.forwarded, stats.to_vehicle.ignored) == (2, 2, 3)
    assert (stats.to_companion.received, stats.to_companion.forwarded) == (3, 3)


def test_with_a_key_only_a_signed_heartbeat_binds_or_moves_the_companion(ends):
    companion, vehicle = ends
    key = os.urandom(32)
    signed = mavlink2.MAVLink(None, srcSystem=245, srcComponent=191)
    enable_signing(signed, key, link_id=0)
    spoofer = udp()
    relay = Relay(RelayConfig.symmetric((LOOPBACK, 0), vehicle.getsockname(), seed=7,
                                        signing_key=key, move_quiet_s=0.2))
    with relay:
        spoofer.sendto(companion_heartbeat(), relay.listen_address)      # unsigned: refused
        spoofer.sendto(b"raw bytes", relay.listen_address)
        time.sleep(0.05)
        companion.sendto(companion_heartbeat(signed), relay.listen_address)
        assert vehicle.recv(300)[0] == 0xFD
        time.sleep(0.25)
        spoofer.sendto(companion_heartbeat(), relay.listen_address)      # quiet, but unsigned
        wrong = mavlink2.MAVLink(None, srcSystem=245, srcComponent=191)
        enable_signing(wrong, os.urandom(32), link_id=0)
        spoofer.sendto(companion_heartbeat(wrong), relay.listen_address)  # signed, wrong key
        assert drain(vehicle, 0.1) == []
        stats = relay.stop()
    spoofer.close()
    assert stats.companion == companion.getsockname() and stats.companion_moves == 0
    assert stats.to_vehicle.ignored == 4 and stats.to_vehicle.forwarded == 1


def test_datagram_gate_sans_io():
    gate = DatagramGate(move_quiet_s=1.0)
    a, b = ("127.0.0.1", 1000), ("127.0.0.1", 2000)
    hb = companion_heartbeat()
    assert gate.admit(hb, a, 0.0) and gate.sysid == 245
    assert not gate.admit(hb, b, 0.5)                      # a is not quiet
    assert gate.admit(b"x", a, 0.9)
    other_system = companion_heartbeat(mavlink2.MAVLink(None, srcSystem=7, srcComponent=191))
    assert not gate.admit(other_system, b, 3.0)            # quiet, but another system
    bad = bytearray(hb)
    bad[-1] ^= 0xFF
    assert not gate.admit(bytes(bad), b, 3.0)              # quiet, but a wrong CRC
    assert gate.admit(hb, b, 3.0) and gate.source == b and gate.moves == 1
    assert gate.ignored == 3


def test_cli_signing_key_binds_the_companion_to_a_signed_heartbeat(ends, tmp_path):
    companion, vehicle = ends
    key = os.urandom(32)
    (tmp_path / "k.hex").write_text(key.hex() + "\n")
    proc = _cli("--listen", f"{LOOPBACK}:0", "--to", "%s:%d" % vehicle.getsockname(), "--stats-interval",
                "0", "--json", "--signing-key", str(tmp_path / "k.hex"))
    try:
        port = int(re.search(r"companion -> 127\.0\.0\.1:(\d+) ->", proc.stderr.readline()).group(1))
        spoofer = udp()
        spoofer.sendto(companion_heartbeat(), (LOOPBACK, port))         # unsigned: ignored
        signed = mavlink2.MAVLink(None, srcSystem=245, srcComponent=191)
        enable_signing(signed, key, link_id=0)
        time.sleep(0.05)
        companion.sendto(companion_heartbeat(signed), (LOOPBACK, port))
        assert vehicle.recv(300)[0] == 0xFD
        assert drain(vehicle, 0.1) == []
        spoofer.close()
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    import json
    doc = json.loads(out)
    assert doc["companion"] == list(companion.getsockname()) and doc["to_vehicle"]["ignored"] == 1


def test_cli_bad_signing_key_exits_2_naming_the_flag(capsys, tmp_path):
    status, err = run_cli(capsys, "--listen", f"{LOOPBACK}:0", "--to", f"{LOOPBACK}:9",
                          "--signing-key", str(tmp_path / "missing.key"))
    assert status == 2 and "argument --signing-key:" in err and "keygen" in err, err
