"""MAVLink 2 signing: key files, keygen, codec set-up, and the acceptance policy."""
import hashlib
import os
import socket
import stat
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from quadlink.mavlink import signing as sg
from quadlink.base.config import ConfigError
from quadlink.mavlink.signing import SigningPolicy

NOW_S = 1_750_000_000.0                 # a fixed "now" (2025) for the policy's clock
KEY = sg.passphrase_to_key("quadlink test key")
OTHER_KEY = sg.passphrase_to_key("somebody else")


def codec(key=KEY, *, sysid=245, compid=191, link_id=1, now_s=NOW_S):
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        sg.enable_signing(mav, key, link_id=link_id, now_s=now_s)
    return mav


def frame(mav, msg):
    data = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return data


def command(mav):
    return frame(mav, mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))


def heartbeat(mav):
    return frame(mav, mav.heartbeat_encode(18, 8, 0, 0, 0))


def radio_status(mav):
    return frame(mav, mav.radio_status_encode(200, 190, 80, 40, 30, 0, 0))


# ---------------------------------------------------------------------------------------------
# key files

def test_passphrase_hash_is_sha256_of_the_ascii_bytes_as_in_mavproxy():
    # MAVProxy's `signing setup PASSPHRASE`: hashlib.sha256(passphrase.encode('ascii')).digest()
    assert sg.passphrase_to_key("hello") == bytes.fromhex(
        "2cf24dba5fb0a30e26e83b2ac5b9e29e1b161e5c1fa7425e73043362938b9824")
    assert sg.passphrase_to_key("two words") == hashlib.sha256(b"two words").digest()


def test_key_file_forms(tmp_path):
    raw = bytes(range(200, 232))                        # 32 bytes, not printable
    (tmp_path / "raw").write_bytes(raw)
    (tmp_path / "hex").write_text(raw.hex().upper() + "\n")
    (tmp_path / "phrase").write_text("  my secret phrase\n")
    (tmp_path / "phrase32").write_text("a" * 32 + "\n")  # 33 bytes: a passphrase
    (tmp_path / "phrase31").write_text("b" * 31 + "\n")  # 32 bytes, but text: a passphrase
    assert sg.load_key(tmp_path / "raw") == raw
    assert sg.load_key(tmp_path / "hex") == raw
    assert sg.load_key(tmp_path / "phrase") == hashlib.sha256(b"my secret phrase").digest()
    assert sg.load_key(tmp_path / "phrase32") == hashlib.sha256(b"a" * 32).digest()
    assert sg.load_key(tmp_path / "phrase31") == hashlib.sha256(b"b" * 31).digest()


@pytest.mark.parametrize("content, words", [
    (b"", "empty"), (b"\n  \n", "empty"), (b"a" * 32, "could be a raw key or a passphrase"),
    (b"one\ntwo\n", "more than one line"), ("pässword\n".encode(), "non-ASCII"),
    (bytes(32), "all-zero"), (("0" * 64).encode(), "all-zero"),
    (b"\xff\xfe" * 20, "binary"),
])
def test_bad_key_files_say_what_is_wrong(tmp_path, content, words):
    path = tmp_path / "key"
    path.write_bytes(content)
    with pytest.raises(ConfigError, match=words) as e:
        sg.load_key(path)
    assert str(path) in str(e.value)


def test_missing_key_file_points_at_keygen(tmp_path):
    with pytest.raises(ConfigError, match="quadlink keygen"):
        sg.load_key(tmp_path / "nope")


# ---------------------------------------------------------------------------------------------
# keygen

@pytest.fixture
def run_cli(capsys):
    """`quadlink ARGS` in-process: (exit status, stdout, stderr)."""
    import quadlink.cli.main as cli

    def run(*args):
        try:
            status = cli.main(list(args))
        except SystemExit as e:
            status = e.code
        out = capsys.readouterr()
        return status, out.out, out.err
    return run


def test_keygen_writes_a_random_key_with_mode_0600(tmp_path, run_cli):
    path = tmp_path / "k.key"
    status, out, _ = run_cli("keygen", str(path))
    assert status == 0 and str(path) in out
    key = path.read_bytes()
    assert len(key) == 32 and sg.load_key(path) == key
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert key.hex() not in out                          # never print the secret
    run_cli("keygen", str(tmp_path / "k2.key"))
    assert (tmp_path / "k2.key").read_bytes() != key


def test_keygen_refuses_to_overwrite_without_force(tmp_path, run_cli):
    path = tmp_path / "k.key"
    path.write_bytes(b"old")
    status, _, err = run_cli("keygen", str(path))
    assert status == 2 and "--force" in err and "already exists" in err
    assert path.read_bytes() == b"old"
    os.chmod(path, 0o644)
    status, _, _ = run_cli("keygen", str(path), "--force")
    assert status == 0 and len(path.read_bytes()) == 32
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert [p.name for p in tmp_path.iterdir()] == ["k.key"]     # no temporary left behind


def test_keygen_hex_form_round_trips(tmp_path, run_cli):
    path = tmp_path / "k.hex"
    assert run_cli("keygen", "--hex", str(path))[0] == 0
    text = path.read_text()
    assert len(text) == 65 and text.endswith("\n")
    assert sg.load_key(path) == bytes.fromhex(text.strip())


def test_keygen_into_a_missing_directory_is_a_clear_error(tmp_path, run_cli):
    status, _, err = run_cli("keygen", str(tmp_path / "no" / "k.key"))
    assert status == 2 and "does not exist" in err


# ---------------------------------------------------------------------------------------------
# pymavlink codec set-up

def test_enable_signing_signs_outgoing_frames_with_link_id_and_clock():
    mav = codec(link_id=7)
    data = command(mav)
    unsigned = command(codec(None))
    assert data[2] & 0x01 and len(data) == len(unsigned) + 13
    assert data[-13] == 7
    ts = int.from_bytes(data[-12:-6], "little")
    assert ts == sg.signing_timestamp(NOW_S)
    assert int.from_bytes(command(mav)[-12:-6], "little") == ts + 1      # +1 per frame


def test_enable_signing_never_moves_the_timestamp_back():
    mav = codec(now_s=NOW_S + 100)
    sg.enable_signing(mav, KEY, link_id=1, now_s=NOW_S)
    assert mav.signing.timestamp == sg.signing_timestamp(NOW_S + 100)


def test_signing_timestamp_epoch():
    assert sg.signing_timestamp(1420070400.0) == 0
    assert sg.signing_timestamp(1420070401.5) == 150_000
    assert sg.signing_timestamp(0.0) == 0


def test_enable_signing_refuses_mavlink1_and_bad_arguments():
    from pymavlink.dialects.v10 import common as mavlink1
    with pytest.raises(ConfigError, match="MAVLINK20=1"):
        sg.enable_signing(mavlink1.MAVLink(None), KEY, link_id=0)
    with pytest.raises(ConfigError, match="32 bytes"):
        sg.enable_signing(codec(None), b"short", link_id=0)
    with pytest.raises(ConfigError, match="link_id"):
        sg.enable_signing(codec(None), KEY, link_id=256)


def test_pymavlinks_own_enforcement_with_the_allow_list():
    rx = mavlink2.MAVLink(None, 1, 1)
    sg.enable_signing(rx, KEY, link_id=0, now_s=NOW_S, allow_unsigned_callback=sg.allow_ids_callback())
    tx, plain = codec(), codec(None)
    assert rx.parse_buffer(command(tx))[0].get_signed()
    assert rx.parse_buffer(heartbeat(plain))                     # allow-listed
    with pytest.raises(mavlink2.MAVError, match="Invalid signature"):
        rx.parse_buffer(command(plain))


def test_pymavlinks_stream_table_is_poisoned_by_a_forged_frame():
    """Why acceptance is not left to pymavlink 2.4.50: check_signature() stores the timestamp
    before verifying the signature. If this starts failing, pymavlink fixed it."""
    rx = mavlink2.MAVLink(None, 1, 1)
    sg.enable_signing(rx, KEY, link_id=0, now_s=NOW_S)
    tx = codec(link_id=1)
    forger = codec(OTHER_KEY, link_id=1, now_s=NOW_S + 3600)      # same stream, far-future clock
    rx.parse_buffer(command(tx))
    with pytest.raises(mavlink2.MAVError):
        rx.parse_buffer(command(forger))
    with pytest.raises(mavlink2.MAVError):                         # genuine, yet rejected
        rx.parse_buffer(command(tx))
    policy = SigningPolicy(KEY)                                    # ours is not fooled
    assert policy.check(command(tx), NOW_S)
    assert policy.check(command(forger), NOW_S).reason == "bad_signature"
    assert policy.check(command(tx), NOW_S).reason == "signed"


# ---------------------------------------------------------------------------------------------
# the acceptance policy

def test_signed_frame_is_accepted_and_opens_its_stream():
    policy, tx = SigningPolicy(KEY), codec(sysid=245, compid=191, link_id=4)
    v = policy.check(command(tx), NOW_S)
    assert v.accepted and v.reason == "signed" and v.msg_id == 76
    assert v.stream == (245, 191, 4)
    assert policy.last_timestamp((245, 191, 4)) == v.timestamp
    assert policy.stats().accepted_signed == 1 and policy.stats().streams == 1


def test_unsigned_frames_are_rejected_except_heartbeat_and_radio_status():
    policy, plain = SigningPolicy(KEY), codec(None)
    assert policy.check(command(plain), NOW_S).reason == "unsigned"
    assert not policy.check(command(plain), NOW_S)
    assert policy.check(heartbeat(plain), NOW_S).reason == "allowlisted"
    assert policy.check(radio_status(plain), NOW_S).reason == "allowlisted"
    s = policy.stats()
    assert (s.rejected_unsigned, s.accepted_allowlisted, s.rejected) == (2, 2, 2)


def test_allow_list_is_configurable():
    policy = SigningPolicy(KEY, allow_unsigned_ids=())
    assert policy.check(heartbeat(codec(None)), NOW_S).reason == "unsigned"


def test_wrong_key_is_rejected_and_leaves_no_trace():
    policy = SigningPolicy(KEY)
    forger = codec(OTHER_KEY, link_id=1, now_s=NOW_S + 3600)
    v = policy.check(command(forger), NOW_S)
    assert not v and v.reason == "bad_signature"
    assert policy.stats().streams == 0
    assert policy.local_timestamp(NOW_S) == sg.signing_timestamp(NOW_S)   # clock not moved


def test_tampered_payload_is_rejected():
    data = bytearray(command(codec()))
    data[12] ^= 0x01
    assert SigningPolicy(KEY).check(bytes(data), NOW_S).reason == "bad_signature"


def test_replayed_frame_is_rejected():
    policy, tx = SigningPolicy(KEY), codec()
    first, second = command(tx), command(tx)
    assert policy.check(first, NOW_S) and policy.check(second, NOW_S)
    assert policy.check(second, NOW_S).reason == "replay"
    assert policy.check(first, NOW_S).reason == "replay"            # older than the last
    assert policy.stats().rejected_replay == 2


def test_streams_are_separate_per_system_component_and_link():
    policy = SigningPolicy(KEY)
    a = command(codec(sysid=245, compid=191, link_id=1, now_s=NOW_S + 1))
    b = command(codec(sysid=245, compid=191, link_id=2))            # older, other link
    c = command(codec(sysid=246, compid=191, link_id=1))            # older, other system
    assert policy.check(a, NOW_S) and policy.check(b, NOW_S) and policy.check(c, NOW_S)
    assert policy.stats().streams == 3


def test_frames_more_than_a_minute_behind_the_local_clock_are_rejected():
    policy = SigningPolicy(KEY)
    stale = codec(now_s=NOW_S - 61)
    assert policy.check(command(stale), NOW_S).reason == "too_old"
    fresh = codec(now_s=NOW_S - 59)
    assert policy.check(command(fresh), NOW_S).reason == "signed"
    # the age rule holds for a known stream too, not only for its first frame
    assert policy.check(command(fresh), NOW_S + 62).reason == "too_old"
    assert policy.stats().rejected_too_old == 2


def test_a_sender_that_never_refreshes_its_timestamp_goes_stale_after_a_minute():
    policy, tx = SigningPolicy(KEY), codec()
    assert policy.check(command(tx), NOW_S)
    assert policy.check(command(tx), NOW_S + 61).reason == "too_old"   # +1 tick per frame only
    assert sg.refresh_timestamp(tx, NOW_S + 61) == sg.signing_timestamp(NOW_S + 61)
    assert policy.check(command(tx), NOW_S + 61).reason == "signed"
    assert sg.refresh_timestamp(tx, NOW_S) == sg.signing_timestamp(NOW_S + 61) + 1  # never back


def test_age_rule_can_be_limited_to_new_streams_like_pymavlink_and_the_c_library():
    policy, tx = SigningPolicy(KEY, age_check_known_streams=False), codec()
    assert policy.check(command(tx), NOW_S)
    assert policy.check(command(tx), NOW_S + 600).reason == "signed"   # known stream
    assert policy.check(command(codec(link_id=2)), NOW_S + 600).reason == "too_old"


def test_attached_codec_keeps_its_outgoing_timestamp_at_the_wall_clock():
    policy, own = SigningPolicy(KEY), codec(sysid=1, compid=1, link_id=0)
    policy.attach(own, link_id=0, now_s=NOW_S)
    policy.check(heartbeat(codec(None)), NOW_S + 300)
    assert own.signing.timestamp == sg.signing_timestamp(NOW_S + 300)


def test_accepted_newer_peer_clock_moves_the_local_clock_and_the_codec():
    policy, own = SigningPolicy(KEY), codec(sysid=1, compid=1, link_id=0)
    policy.attach(own, link_id=0, now_s=NOW_S)
    ahead = codec(now_s=NOW_S + 120)                                # a peer two minutes ahead
    assert policy.check(command(ahead), NOW_S)
    assert own.signing.timestamp >= sg.signing_timestamp(NOW_S + 120)
    # now a frame stamped with our wall clock is two minutes behind the local clock
    assert policy.check(command(codec(sysid=9, now_s=NOW_S)), NOW_S).reason == "too_old"


def test_allowlisted_messages_pass_even_when_failing_a_check_and_are_counted():
    policy = SigningPolicy(KEY)
    v = policy.check(heartbeat(codec(OTHER_KEY)), NOW_S)
    assert v.accepted and v.reason == "allowlisted"
    assert policy.stats().allowlisted_failed_check == 1 and policy.stats().streams == 0


@pytest.mark.parametrize("mangle", [
    lambda f: f[:-1],                                               # truncated
    lambda f: f + b"\x00",                                          # trailing byte
    lambda f: bytes([f[0], f[1], f[2] | 0x02]) + f[3:],             # unknown incompat flag
    lambda f: b"\x55" + f[1:],                                      # not a MAVLink frame
    lambda f: b"",
])
def test_malformed_frames_are_rejected(mangle):
    policy = SigningPolicy(KEY)
    assert policy.check(mangle(command(codec())), NOW_S).reason == "malformed"
    assert policy.stats().rejected_malformed == 1


def test_mavlink1_frames_count_as_unsigned():
    from pymavlink.dialects.v10 import common as mavlink1
    m1 = mavlink1.MAVLink(None, 245, 191)
    policy = SigningPolicy(KEY)
    assert policy.check(m1.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(m1), NOW_S).reason == "unsigned"
    assert policy.check(m1.heartbeat_encode(18, 8, 0, 0, 0).pack(m1), NOW_S).reason == "allowlisted"


def test_attached_codec_parses_everything_and_the_policy_filters():
    vehicle = mavlink2.MAVLink(None, 1, 1)
    policy = SigningPolicy(KEY)
    policy.attach(vehicle, link_id=0, now_s=NOW_S)
    tx, plain, forger = codec(), codec(None), codec(OTHER_KEY)
    good = command(tx)
    stream = good + command(plain) + command(forger) + heartbeat(plain) + good
    msgs = vehicle.parse_buffer(stream)                             # no MAVError from the codec
    assert len(msgs) == 5
    kept = policy.filter(msgs, NOW_S)
    assert [m.get_type() for m in kept] == ["COMMAND_LONG", "HEARTBEAT"]
    assert policy.stats().rejected_by_reason() == {
        "unsigned": 1, "bad_signature": 1, "replay": 1, "too_old": 0, "malformed": 0}
    # and what the vehicle sends is signed with the shared key
    reply = frame(vehicle, vehicle.command_ack_encode(400, 0, 0, 0, 245, 191))
    assert SigningPolicy(KEY).check(reply, NOW_S).reason == "signed"


def test_policy_rejects_bad_construction():
    with pytest.raises(ConfigError, match="32 bytes"):
        SigningPolicy(b"x" * 31)
    with pytest.raises(ConfigError, match="max_age_s"):
        SigningPolicy(KEY, max_age_s=-1)


def test_stats_are_frozen():
    stats = SigningPolicy(KEY).stats()
    with pytest.raises(Exception):
        stats.rejected_replay = 1


# ---------------------------------------------------------------------------------------------
# over UDP, through the relay

def test_signed_link_over_udp_through_a_duplicating_relay():
    """The relay is transparent to signing: its duplicates arrive as replays and are refused."""
    from quadlink.mavlink.relay import FaultSpec, Relay, RelayConfig, TO_VEHICLE
    now = time.time()
    companion_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    companion_sock.bind(("127.0.0.1", 0))
    vehicle_sock.bind(("127.0.0.1", 0))
    vehicle_sock.settimeout(0.3)
    vehicle = mavlink2.MAVLink(None, 1, 1)
    policy = SigningPolicy(KEY)
    policy.attach(vehicle, link_id=0, now_s=now)
    companion, outsider = codec(now_s=now), codec(None)
    cfg = RelayConfig.symmetric(("127.0.0.1", 0), vehicle_sock.getsockname(),
                                FaultSpec(duplicate=1.0), directions=(TO_VEHICLE,), seed=1)
    try:
        with Relay(cfg) as relay:
            for _ in range(5):
                companion_sock.sendto(command(companion), relay.listen_address)
            companion_sock.sendto(command(outsider), relay.listen_address)
            companion_sock.sendto(heartbeat(outsider), relay.listen_address)
            kept = []
            try:
                while True:
                    data = vehicle_sock.recv(1024)
                    kept += policy.filter(vehicle.parse_buffer(data) or [], time.time())
            except socket.timeout:
                pass
    finally:
        companion_sock.close()
        vehicle_sock.close()
    # an unsigned, allow-listed HEARTBEAT has nothing to replay-check: both copies pass
    assert [m.get_type() for m in kept] == ["COMMAND_LONG"] * 5 + ["HEARTBEAT"] * 2
    s = policy.stats()
    assert (s.accepted_signed, s.rejected_replay, s.rejected_unsigned) == (5, 5, 2)
    assert s.accepted_allowlisted == 2
