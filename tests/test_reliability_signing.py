"""MAVLink 2 signing against an attacker on the vehicle's own port.

With `--signing-key`, the vehicle believes only correctly signed, fresh frames (HEARTBEAT and
RADIO_STATUS may come unsigned, but such a frame must not redirect the link's replies).
"""
from __future__ import annotations

import os
import socket
import threading
import time

from pymavlink.dialects.v20 import common as mavlink2

from quadlink.companion.mission import Outcome
from quadlink.companion.offboard import fly
from quadlink.mavlink.signing import enable_signing, load_key

from test_fly_support import fly_config, free_udp_port

PX4_OFFBOARD = 6 << 16


def make_vehicle(key_file, *, lockstep=True):
    from quadlink.cli.sim import make_server
    dead = free_udp_port()
    return make_server(None, "nominal", lockstep=lockstep, signing_key_file=str(key_file),
                       api_bind_port=0, gcs_bind_port=0, api_remote_port=dead, gcs_remote_port=dead)


def key_file(tmp_path, name="key.hex"):
    path = tmp_path / name
    path.write_text(os.urandom(32).hex() + "\n")
    return path


def attack_frames() -> list[bytes]:
    """Everything an unsigned (or wrongly keyed) attacker would try, MAVLink 2 and 1."""
    msgs = [
        mavlink2.MAVLink_command_long_message(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0),   # force disarm
        mavlink2.MAVLink_command_long_message(1, 1, 400, 0, 1, 21196, 0, 0, 0, 0, 0),   # force arm
        mavlink2.MAVLink_command_long_message(1, 1, 176, 0, 1, 4, 6, 0, 0, 0, 0),       # LAND
        mavlink2.MAVLink_command_long_message(1, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0),        # NAV_LAND
        mavlink2.MAVLink_set_mode_message(1, 1, (4 << 16) | (3 << 24)),                 # Hold
        mavlink2.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 0.1, 9),
        mavlink2.MAVLink_param_set_message(1, 1, b"QL_SP_RATE_MAX", 0.5, 9),
        mavlink2.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0], 5.0, 5.0, 0, 1.0),
        mavlink2.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [1, 1, 1, 0, 0, 0, 0, 0]),
        mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3),   # allow-listed: the hijack attempt
    ]
    unsigned = mavlink2.MAVLink(None, srcSystem=245, srcComponent=191)
    wrong = mavlink2.MAVLink(None, srcSystem=245, srcComponent=191)
    enable_signing(wrong, os.urandom(32), link_id=0)
    out = []
    for m in msgs:
        out.append(m.pack(unsigned))
        out.append(m.pack(unsigned, force_mavlink1=True))
        out.append(m.pack(wrong))
    return out


def test_unsigned_attacker_cannot_touch_a_signed_flight(tmp_path):
    kf = key_file(tmp_path)
    server = make_vehicle(kf)
    attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    attacker.bind(("127.0.0.1", 0))
    stop = threading.Event()
    sent = [0]
    frames = attack_frames()

    def attack():
        port = server.ports["api"]
        while not stop.is_set():
            for f in frames:
                attacker.sendto(f, ("127.0.0.1", port))
                sent[0] += 1
            time.sleep(0.01)

    with server:
        ap = server.vehicle.ap
        params0 = dict(ap.params)
        t = threading.Thread(target=attack, daemon=True)
        t.start()
        try:
            res = fly(fly_config(server.ports["api"], tmp_path / "log", duration_s=6.0, link=dict(signing_key=load_key(kf))))
        finally:
            stop.set()
            t.join(2)
        api = server.links["api"]
        params1 = dict(ap.params)
        # the vehicle never redirected its replies to the attacker (unsigned HEARTBEATs)
        peer_is_attacker = api.peer == attacker.getsockname()
    attacker.close()
    assert res.outcome is Outcome.COMPLETED, res.reason
    assert not peer_is_attacker
    # the companion's own PARAM_SETs (lockstep rate, takeoff altitude) are the only writes that landed
    changed = {k for k in params0 if params0[k] != params1[k]}
    assert changed <= {"QL_LOCKSTEP_HZ", "MIS_TAKEOFF_ALT"}, changed
    assert params1["COM_OF_LOSS_T"] == params0["COM_OF_LOSS_T"] and params1["QL_SP_RATE_MAX"] == params0["QL_SP_RATE_MAX"]
    # every attacking frame but the allow-listed heartbeats was rejected and counted
    per_round = len(frames) - 3
    assert api.stats.bad_signatures >= 0.9 * per_round * (sent[0] / len(frames)), (api.stats, sent)
    rms = res.metrics["steady_rms_error_m"]
    assert rms < 0.01, rms      # nominal helix, absmc-ext, rates: 0.37 mm clean (docs/companion.md)


def deliver(server, codec_frames, link="api"):
    """Drive a server that is not started: datagrams in, handled as VehicleServer.run does."""
    lk = server.links[link]
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    for f in codec_frames:
        rx0 = lk.stats.rx_datagrams
        s.sendto(f, ("127.0.0.1", lk.port))
        msgs = []
        for _ in range(1000):
            msgs += lk.receive()
            if lk.stats.rx_datagrams > rx0:
                break
        for m in msgs:
            server.vehicle.handle(m, link)
        server.vehicle.drain()
    addr = s.getsockname()
    s.close()
    return addr


def signed_codec(key, *, link_id=0, now_s=None):
    c = mavlink2.MAVLink(None, srcSystem=245, srcComponent=191)
    enable_signing(c, key, link_id=link_id, now_s=now_s)
    return c


def test_replayed_and_stale_signed_frames_are_rejected(tmp_path):
    kf = key_file(tmp_path)
    key = load_key(kf)
    server = make_vehicle(kf, lockstep=False)
    try:
        ap, stats = server.vehicle.ap, server.links["api"].stats
        c = signed_codec(key)
        first = mavlink2.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 2.0, 9).pack(c)
        second = mavlink2.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 3.0, 9).pack(c)
        deliver(server, [first, second])
        assert ap.params["COM_OF_LOSS_T"] == 3.0 and stats.bad_signatures == 0
        deliver(server, [first])                          # the captured frame, replayed
        assert ap.params["COM_OF_LOSS_T"] == 3.0 and stats.bad_signatures == 1
        # a frame signed two minutes ago, on a stream the vehicle has not seen yet (another
        # link id): older than the guide's one-minute limit
        old = signed_codec(key, link_id=7, now_s=time.time() - 120.0)
        deliver(server, [mavlink2.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 4.0, 9).pack(old)])
        assert ap.params["COM_OF_LOSS_T"] == 3.0 and stats.bad_signatures == 2
        # a replayed arm is refused the same way
        arm = mavlink2.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(c)
        disarm = mavlink2.MAVLink_command_long_message(1, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0).pack(c)
        deliver(server, [arm, disarm])
        assert not ap.armed
        deliver(server, [arm])
        assert not ap.armed and stats.bad_signatures == 3
    finally:
        server.close()


def test_unsigned_heartbeat_does_not_redirect_the_link(tmp_path):
    """Link hijack: each UDP link replies to whoever last sent it a valid frame; with signing on
    an unsigned (allow-listed) HEARTBEAT is believed but must not move the replies."""
    kf = key_file(tmp_path)
    server = make_vehicle(kf, lockstep=False)
    try:
        lk = server.links["api"]
        c = signed_codec(load_key(kf))
        companion = deliver(server, [mavlink2.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3).pack(c)])
        assert lk.peer == companion
        unsigned = mavlink2.MAVLink(None, srcSystem=245, srcComponent=191)
        deliver(server, [mavlink2.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3).pack(unsigned)])
        assert lk.peer == companion
        assert lk.stats.rx_msgs == 2          # ... though the heartbeat itself was accepted
    finally:
        server.close()


def test_signing_key_is_wired_on_sim_fly_and_relay_command_lines(tmp_path):
    """`--signing-key FILE` on each command that takes one reaches what signs or verifies:
    `quadlink sim` -> the vehicle's links sign with it (sim_bridge/links.py); `quadlink fly` ->
    FlyConfig.signing_key, which quadlink/companion/connection.py hands to the link;
    `quadlink relay` -> RelayConfig.signing_key -> the relay's DatagramGate
    (quadlink/mavlink/relay.py, quadlink/mavlink/binding.py), which verifies the companion's
    heartbeats and never signs. The relay through real UDP: tests/test_relay_binding.py."""
    from quadlink.cli.main import build_parser
    from quadlink.cli.fly import build_config as fly_config_of
    from quadlink.cli.relay import build_config as relay_config_of
    from quadlink.cli.sim import make_server
    from quadlink.mavlink.relay import Relay

    kf = key_file(tmp_path)
    key = load_key(kf)
    parser = build_parser()
    sim_args = parser.parse_args(["sim", "--signing-key", str(kf)])
    dead = free_udp_port()
    server = make_server(None, "nominal", signing_key_file=sim_args.signing_key, api_bind_port=0,
                         gcs_bind_port=0, api_remote_port=dead, gcs_remote_port=dead)
    try:
        for name, lk in server.links.items():
            assert lk.signing is not None and bytes(lk.mav.signing.secret_key) == key, name
    finally:
        server.close()
    fly_args = parser.parse_args(["fly", "--signing-key", str(kf), "--log", str(tmp_path / "log")])
    assert fly_config_of(fly_args).link.signing_key == key
    relay_args = parser.parse_args(["relay", "--listen", "127.0.0.1:0", "--to", "127.0.0.1:9",
                                    "--signing-key", str(kf)])
    rcfg = relay_config_of(relay_args)
    assert rcfg.signing_key == key
    gate = Relay(rcfg)._gate   # sans-I/O: which sender binds the companion side
    hb = mavlink2.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3)
    unsigned = mavlink2.MAVLink(None, srcSystem=245, srcComponent=191)
    assert not gate.admit(hb.pack(unsigned), ("127.0.0.1", 1), 0.0)
    assert gate.admit(hb.pack(signed_codec(key)), ("127.0.0.1", 2), 0.1)
