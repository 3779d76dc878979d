"""MAVLink 2 message signing: key files, codec set-up, and an acceptance policy.

Shared by the vehicle (sim_bridge), the companion and the tools. The rules implemented
here are those of the MAVLink signing guide (https://mavlink.io/en/guide/message_signing.html):

- signature = first 48 bits of SHA-256(secret_key + header + payload + CRC + link_id +
  timestamp); the timestamp is 48 bits of 10 us ticks since 2015-01-01 00:00 UTC;
- a signed frame is discarded if its signature does not match, if its timestamp is not
  greater than the last accepted one of its (system id, component id, link id) stream, or if
  it is more than one minute (6 000 000 ticks) behind the local signing clock;
- the local clock is max(wall clock, last accepted incoming timestamp) and advances by one
  per frame sent; the timestamp of a wrongly signed frame must never move it;
- unsigned frames are rejected except for a system-specific allow-list.

Where the work is split with pymavlink 2.4.50 (generated `MAVLink` class, dialects/v20):

pymavlink *signs* outgoing frames correctly (`MAVLink_message.sign_packet`: link id,
timestamp, then `timestamp += 1`) and *parses* signed frames; we use both unchanged.
Its `decode()` also enforces signatures whenever `mav.signing.secret_key` is set
(`check_signature`: stream table keyed by (link_id, sysid, compid), `<=` last timestamp
rejected, a new stream more than a minute behind `mav.signing.timestamp` rejected), raising
`MAVError("Invalid signature")` unless `allow_unsigned_callback(mav, msg_id)` says yes.
That enforcement falls short of the guide in four ways, which is why acceptance lives in
`SigningPolicy` below rather than in the codec:

1. it records a frame's timestamp in the stream table *before* checking the signature, so one
   forged frame carrying a large timestamp makes every later genuine frame of that stream
   look like a replay (the C library checks the signature first);
2. the one-minute age limit applies only to the first frame of a stream (as in the C
   library; the guide states it for every frame), and is measured against
   `mav.signing.timestamp`, which on a bare `MAVLink` codec is 0 until set (mavutil's
   `setup_signing` sets it from the clock), so by default any old captured frame opens a
   new stream;
3. the same `allow_unsigned_callback` is asked about unsigned *and* wrongly signed frames
   and receives only the message id, so a caller cannot tell the two apart or count them;
4. a rejection is a bare `MAVError("Invalid signature")`, with no reason.

(And with no key set, pymavlink accepts signed frames without looking at the signature.)

`enable_signing` still lets a caller use pymavlink's own enforcement (with
`allow_ids_callback`) where those limits do not matter; `SigningPolicy.attach` instead makes
the codec pass every frame through and leaves acceptance to `SigningPolicy.accept`.

A contract for every signing sender: pymavlink advances the outgoing timestamp by one tick
per frame only, so it falls behind the wall clock; call `refresh_timestamp(mav, now_s)` every
few seconds (a codec attached to a `SigningPolicy` gets this on every `check`), or a peer
applying the guide's one-minute rule will start rejecting the link a minute in.

Key files (`load_key`) hold the 32-byte secret as raw bytes, as 64 hex digits, or as a text
passphrase hashed the way MAVProxy's `signing setup PASSPHRASE` does: SHA-256 of the
passphrase's ASCII bytes (MAVProxy/modules/mavproxy_signing.py, `passphrase_to_key`), so a
vehicle set up from MAVProxy and a quadlink key file with the same passphrase agree.
"""
from __future__ import annotations

import dataclasses
import hashlib
import hmac
import os
import re
import secrets
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Iterable

from quadlink.base.config import ConfigError

KEY_LEN_B = 32
MAVLINK_EPOCH_UNIX_S = 1420070400          # 2015-01-01T00:00:00Z
TICKS_PER_S = 100_000                      # signing timestamps count 10 us ticks
MAX_AGE_TICKS = 6_000_000                  # one minute: the guide's limit behind the local clock

MSG_ID_HEARTBEAT = 0
MSG_ID_RADIO_STATUS = 109
# The project's default allow-list. For comparison: PX4's MavlinkSignControl accepts unsigned
# RADIO_STATUS, ADSB_VEHICLE and COLLISION (not HEARTBEAT); MAVProxy RADIO and RADIO_STATUS.
# An allow-listed message is unauthenticated and has no replay protection, so anyone on the
# network can forge or replay it: nothing safety-relevant (a link-loss failsafe fed by
# HEARTBEATs, say) should be driven by an unsigned HEARTBEAT when signing is on.
DEFAULT_ALLOW_UNSIGNED = frozenset({MSG_ID_HEARTBEAT, MSG_ID_RADIO_STATUS})

_STX_V1 = 0xFE
_STX_V2 = 0xFD
_IFLAG_SIGNED = 0x01
_HEADER_V2_B = 10
_HEADER_V1_B = 6
_CRC_B = 2
_SIGNATURE_BLOCK_B = 13                    # link id (1) + timestamp (6) + signature (6)

_HEX_KEY_RE = re.compile(r"[0-9a-fA-F]{64}")


# ---------------------------------------------------------------------------------------------
# keys

def passphrase_to_key(passphrase: str) -> bytes:
    """The 32-byte key MAVProxy's `signing setup PASSPHRASE` derives: SHA-256 of the ASCII
    passphrase. Non-ASCII text is refused because MAVProxy could not encode it."""
    if not passphrase:
        raise ConfigError("signing passphrase is empty; write a passphrase, or make a random "
                          "key with `quadlink keygen FILE`")
    try:
        raw = passphrase.encode("ascii")
    except UnicodeEncodeError:
        raise ConfigError("signing passphrase has non-ASCII characters; MAVProxy's `signing setup` "
                          "hashes the ASCII bytes and would refuse it, so use ASCII only") from None
    return hashlib.sha256(raw).digest()


def parse_key(data: bytes, source: str = "signing key") -> bytes:
    """Decode a key file's bytes. Accepted forms, tried in this order:

    - exactly 32 bytes that are not all printable ASCII or whitespace: the raw key (as
      `quadlink keygen` writes it; a random key looks like text with probability ~5e-14);
    - text whose stripped content is 64 hex digits: the key in hex;
    - any other single line of ASCII text: a passphrase, `passphrase_to_key` (leading and
      trailing whitespace, including the newline, is not part of it, as in MAVProxy).

    Exactly 32 printable characters and no newline could be either a raw key or a
    passphrase; that is refused rather than guessed.
    """
    if len(data) == KEY_LEN_B:
        if not all(0x20 <= b < 0x7F or b in b"\t\n\r" for b in data):
            return _check_not_zero(bytes(data), source)       # binary: the raw key
        if data.strip() == data:
            raise ConfigError(f"{source}: 32 printable characters and no newline could be a raw "
                              "key or a passphrase; end the file with a newline if it is a "
                              "passphrase, or make a raw key with `quadlink keygen FILE`")
        # otherwise 32 bytes of text, e.g. a 31-character passphrase and its newline
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{source}: {len(data)} bytes of binary data; a raw key file must be "
                          "exactly 32 bytes (make one with `quadlink keygen FILE`)") from None
    text = text.strip()
    if not text:
        raise ConfigError(f"{source}: the file is empty; write a passphrase or 64 hex digits, "
                          "or make a key with `quadlink keygen FILE`")
    if "\n" in text or "\r" in text:
        raise ConfigError(f"{source}: more than one line; a key file holds one passphrase or "
                          "one 64-hex-digit key on a single line")
    if _HEX_KEY_RE.fullmatch(text):
        return _check_not_zero(bytes.fromhex(text), source)
    try:
        return passphrase_to_key(text)
    except ConfigError as e:
        raise ConfigError(f"{source}: {e}") from None


def load_key(path: str | os.PathLike) -> bytes:
    """Read a signing key file (see `parse_key` for the accepted forms)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{path}: signing key file not found; create one with "
                          f"`quadlink keygen {path}`") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, not a signing key file") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read the signing key file: {e.strerror}") from None
    return parse_key(data, str(path))


def _check_not_zero(key: bytes, source: str) -> bytes:
    if key == bytes(KEY_LEN_B):
        raise ConfigError(f"{source}: the all-zero key means 'signing off' in SETUP_SIGNING; "
                          "make a real key with `quadlink keygen FILE`")
    return key


def generate_key() -> bytes:
    return secrets.token_bytes(KEY_LEN_B)


def write_key_file(path: str | os.PathLike, key: bytes | None = None, *, force: bool = False,
                   as_hex: bool = False) -> Path:
    """Write `key` (a fresh random one by default) to `path` with mode 0600.

    Refuses to replace an existing file unless `force`; with `force` the new file is written
    beside it and renamed over it, so the old key is never half-overwritten and the mode is
    0600 whatever the old file's was.
    """
    path = Path(path)
    key = generate_key() if key is None else bytes(key)
    if len(key) != KEY_LEN_B:
        raise ConfigError(f"a signing key is {KEY_LEN_B} bytes, not {len(key)}")
    _check_not_zero(key, str(path))
    data = (key.hex() + "\n").encode("ascii") if as_hex else key
    if not path.parent.is_dir():
        raise ConfigError(f"{path}: directory {path.parent} does not exist; create it first")
    if path.is_dir():
        raise ConfigError(f"{path}: is a directory; give a file name")
    if not force:
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        except FileExistsError:
            raise ConfigError(f"{path}: already exists; pass --force to replace it (whatever "
                              "shares the old key will stop verifying)") from None
        except OSError as e:
            raise ConfigError(f"{path}: cannot create the key file: {e.strerror}") from None
        _write_all(fd, data)
        return path
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)   # mode 0600
    try:
        _write_all(fd, data)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def _write_all(fd: int, data: bytes) -> None:
    try:
        os.fchmod(fd, 0o600)            # an odd umask may not remove owner bits; be explicit
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
        os.fsync(fd)
    finally:
        os.close(fd)


# ---------------------------------------------------------------------------------------------
# the signing clock and pymavlink codec set-up

def signing_timestamp(unix_s: float) -> int:
    """Signing clock reading for a Unix time: 10 us ticks since 2015-01-01 (never negative)."""
    return max(0, int((unix_s - MAVLINK_EPOCH_UNIX_S) * TICKS_PER_S))


def _check_codec(mav) -> None:
    if not hasattr(mav, "signing"):
        raise TypeError(f"expected a pymavlink MAVLink codec object, got {type(mav).__name__}")
    module = sys.modules.get(type(mav).__module__)
    version = getattr(module, "WIRE_PROTOCOL_VERSION", "2.0")
    if float(version) < 2.0:
        raise ConfigError(f"the codec is MAVLink {version} ({type(mav).__module__}); signing needs "
                          "MAVLink 2: set MAVLINK20=1 before importing pymavlink, or use "
                          "pymavlink.dialects.v20")


def enable_signing(mav, key: bytes, *, link_id: int, now_s: float | None = None,
                   sign_outgoing: bool = True,
                   allow_unsigned_callback: Callable[[object, int], bool] | None = None) -> None:
    """Set signing state on a pymavlink `MAVLink` codec object.

    The outgoing timestamp starts at max(its current value, the wall clock), per the guide's
    start-up rule, so frames are not rejected as a minute stale by a peer. Note that setting
    a key also makes pymavlink's `decode()` enforce signatures on what it parses (see the
    module docstring); `allow_unsigned_callback` is pymavlink's hook for exceptions.
    """
    _check_codec(mav)
    key = bytes(key)
    if len(key) != KEY_LEN_B:
        raise ConfigError(f"a signing key is {KEY_LEN_B} bytes, not {len(key)}")
    if not (isinstance(link_id, int) and 0 <= link_id <= 255):
        raise ConfigError(f"link_id must be an integer in 0..255, not {link_id!r}")
    now_s = time.time() if now_s is None else now_s
    s = mav.signing
    s.secret_key = key
    s.link_id = link_id
    s.timestamp = max(int(s.timestamp), signing_timestamp(now_s))
    s.sign_outgoing = bool(sign_outgoing)
    s.allow_unsigned_callback = allow_unsigned_callback


def refresh_timestamp(mav, now_s: float | None = None) -> int:
    """Advance the codec's outgoing signing timestamp to at least the wall clock.

    pymavlink only adds one per frame sent (10 us), so at any real frame rate a link's
    timestamp falls behind the wall clock by nearly a second per second, and after a minute
    a peer that applies the guide's age rule to every frame (`SigningPolicy` does by
    default) rejects it as too old. Call this at least every few seconds on any
    codec that signs (MAVProxy does it every 10 s); `SigningPolicy.check` does it for its
    attached codec. Never moves the timestamp back. Returns the new timestamp."""
    now_s = time.time() if now_s is None else now_s
    s = mav.signing
    s.timestamp = max(int(s.timestamp), signing_timestamp(now_s))
    return s.timestamp


def disable_signing(mav) -> None:
    """Stop signing and stop pymavlink's enforcement; keeps the timestamp (it must not go back)."""
    s = mav.signing
    s.secret_key = None
    s.sign_outgoing = False
    s.allow_unsigned_callback = None


def allow_ids_callback(msg_ids: Iterable[int] = DEFAULT_ALLOW_UNSIGNED) -> Callable[[object, int], bool]:
    """An `allow_unsigned_callback` for pymavlink's own enforcement that lets `msg_ids`
    through. pymavlink asks it about wrongly signed frames too, as the C library does."""
    allowed = frozenset(int(i) for i in msg_ids)

    def allow(_mav, msg_id: int) -> bool:
        return msg_id in allowed
    return allow


def _codec_accepts_all(_mav, _msg_id: int) -> bool:
    return True


# ---------------------------------------------------------------------------------------------
# acceptance policy (sans-I/O: frames and `now_s` in, verdicts out)

ACCEPT_SIGNED = "signed"
ACCEPT_ALLOWLISTED = "allowlisted"
REJECT_UNSIGNED = "unsigned"
REJECT_BAD_SIGNATURE = "bad_signature"
REJECT_REPLAY = "replay"
REJECT_TOO_OLD = "too_old"
REJECT_MALFORMED = "malformed"
REJECT_REASONS = (REJECT_UNSIGNED, REJECT_BAD_SIGNATURE, REJECT_REPLAY, REJECT_TOO_OLD,
                  REJECT_MALFORMED)


@dataclasses.dataclass(frozen=True)
class Verdict:
    accepted: bool
    reason: str                 # ACCEPT_* or REJECT_*
    msg_id: int | None = None
    stream: tuple[int, int, int] | None = None     # (sysid, compid, link_id) of a signed frame
    timestamp: int | None = None                   # its signing timestamp [10 us ticks]

    def __bool__(self) -> bool:
        return self.accepted


@dataclasses.dataclass(frozen=True)
class SigningStats:
    accepted_signed: int = 0
    accepted_allowlisted: int = 0      # let through by the allow-list (unsigned or failing)
    allowlisted_failed_check: int = 0  # of those, frames that were signed but failed a check
    rejected_unsigned: int = 0
    rejected_bad_signature: int = 0
    rejected_replay: int = 0
    rejected_too_old: int = 0
    rejected_malformed: int = 0
    streams: int = 0

    @property
    def rejected(self) -> int:
        return (self.rejected_unsigned + self.rejected_bad_signature + self.rejected_replay
                + self.rejected_too_old + self.rejected_malformed)

    def rejected_by_reason(self) -> dict[str, int]:
        return {r: getattr(self, f"rejected_{r}") for r in REJECT_REASONS}


class SigningPolicy:
    """Decides which received frames to believe, per the MAVLink signing guide.

    Feed it whole frames (`check(frame, now_s)`) or pymavlink messages (`accept(msg, now_s)`);
    `now_s` is Unix time and drives the local signing clock. Checks, in order: framing,
    signature (constant-time compare), replay (timestamp must exceed the stream's last
    accepted one), age (no more than `max_age_s` behind the local clock). The guide states
    the age rule for every signed frame and that is the default: it bounds how long a
    withheld frame stays deliverable. The C library and pymavlink apply it only to a
    stream's first frame; `age_check_known_streams=False` does the same, for peers that
    never advance their timestamp to the wall clock (see `refresh_timestamp`). Only a fully
    accepted frame updates the stream table and the clock. Message ids in `allow_unsigned_ids` are accepted even when unsigned or failing a
    check (as the C library and pymavlink do for their accept-unsigned callback); they never
    update the stream table.

    CRC is not checked here: use it behind pymavlink's parser (which checks it), or on raw
    frames where the signature already covers the CRC bytes.
    """

    def __init__(self, key: bytes, *, allow_unsigned_ids: Iterable[int] = DEFAULT_ALLOW_UNSIGNED,
                 max_age_s: float = MAX_AGE_TICKS / TICKS_PER_S,
                 age_check_known_streams: bool = True):
        key = bytes(key)
        if len(key) != KEY_LEN_B:
            raise ConfigError(f"a signing key is {KEY_LEN_B} bytes, not {len(key)}")
        if not (max_age_s >= 0):
            raise ConfigError(f"max_age_s must be >= 0, not {max_age_s!r}")
        self._key = key
        self._allow = frozenset(int(i) for i in allow_unsigned_ids)
        self._max_age_ticks = int(round(max_age_s * TICKS_PER_S))
        self._age_known = bool(age_check_known_streams)
        self._streams: dict[tuple[int, int, int], int] = {}
        self._clock_ticks = 0           # highest accepted incoming timestamp (and attach time)
        self._codec = None
        self._counts = {f.name: 0 for f in dataclasses.fields(SigningStats) if f.name != "streams"}

    @property
    def allow_unsigned_ids(self) -> frozenset[int]:
        return self._allow

    # -- the local signing clock --------------------------------------------------------------
    def local_timestamp(self, now_s: float) -> int:
        """max(wall clock, last accepted incoming timestamp, attached codec's send timestamp)."""
        t = max(self._clock_ticks, signing_timestamp(now_s))
        if self._codec is not None:
            t = max(t, int(self._codec.signing.timestamp))
        return t

    # -- codec integration --------------------------------------------------------------------
    def attach(self, mav, *, link_id: int, now_s: float | None = None,
               sign_outgoing: bool = True) -> None:
        """Sign what `mav` sends with this policy's key, and make its `decode()` pass every
        frame through so that `accept()` decides (see the module docstring for why). Each
        `check` then also keeps the codec's outgoing timestamp at least at the wall clock
        and adopts newer accepted peer timestamps, as the guide asks."""
        enable_signing(mav, self._key, link_id=link_id, now_s=now_s, sign_outgoing=sign_outgoing,
                       allow_unsigned_callback=_codec_accepts_all)
        self._codec = mav

    def accept(self, msg, now_s: float) -> Verdict:
        """Verdict on a message decoded by pymavlink (uses its raw frame, `get_msgbuf()`)."""
        return self.check(bytes(msg.get_msgbuf()), now_s)

    def filter(self, msgs, now_s: float) -> list:
        """The messages of `msgs` (e.g. `mav.parse_buffer(datagram) or []`) to believe."""
        return [m for m in msgs if self.accept(m, now_s).accepted]

    # -- the rules ----------------------------------------------------------------------------
    def check(self, frame: bytes, now_s: float) -> Verdict:
        if self._codec is not None:
            refresh_timestamp(self._codec, now_s)
        n = len(frame)
        if n < _HEADER_V1_B + _CRC_B:
            return self._reject(REJECT_MALFORMED, None)
        stx = frame[0]
        if stx == _STX_V1:                      # MAVLink 1 cannot carry a signature
            if n != _HEADER_V1_B + frame[1] + _CRC_B:
                return self._reject(REJECT_MALFORMED, None)
            return self._unsigned(frame[5])
        if stx != _STX_V2 or n < _HEADER_V2_B + _CRC_B:
            return self._reject(REJECT_MALFORMED, None)
        incompat = frame[2]
        msg_id = frame[7] | (frame[8] << 8) | (frame[9] << 16)
        if incompat & ~_IFLAG_SIGNED:           # a flag we do not understand: must drop
            return self._reject(REJECT_MALFORMED, msg_id)
        signed = bool(incompat & _IFLAG_SIGNED)
        if n != _HEADER_V2_B + frame[1] + _CRC_B + (_SIGNATURE_BLOCK_B if signed else 0):
            return self._reject(REJECT_MALFORMED, msg_id)
        if not signed:
            return self._unsigned(msg_id)

        link_id = frame[-13]
        timestamp = int.from_bytes(frame[-12:-6], "little")
        stream = (frame[5], frame[6], link_id)
        expected = hashlib.sha256(self._key + frame[:-6]).digest()[:6]
        if not hmac.compare_digest(expected, frame[-6:]):
            return self._failed(REJECT_BAD_SIGNATURE, msg_id, stream, timestamp)
        last = self._streams.get(stream)
        if last is not None and timestamp <= last:
            return self._failed(REJECT_REPLAY, msg_id, stream, timestamp)
        if (last is None or self._age_known) and \
                timestamp + self._max_age_ticks < self.local_timestamp(now_s):
            return self._failed(REJECT_TOO_OLD, msg_id, stream, timestamp)

        self._streams[stream] = timestamp
        if timestamp > self._clock_ticks:
            self._clock_ticks = timestamp
        if self._codec is not None and timestamp > self._codec.signing.timestamp:
            self._codec.signing.timestamp = timestamp    # the guide: adopt a newer peer clock
        self._counts["accepted_signed"] += 1
        return Verdict(True, ACCEPT_SIGNED, msg_id, stream, timestamp)

    def _unsigned(self, msg_id: int) -> Verdict:
        if msg_id in self._allow:
            self._counts["accepted_allowlisted"] += 1
            return Verdict(True, ACCEPT_ALLOWLISTED, msg_id)
        return self._reject(REJECT_UNSIGNED, msg_id)

    def _failed(self, reason: str, msg_id: int, stream, timestamp) -> Verdict:
        if msg_id in self._allow:
            self._counts["accepted_allowlisted"] += 1
            self._counts["allowlisted_failed_check"] += 1
            return Verdict(True, ACCEPT_ALLOWLISTED, msg_id, stream, timestamp)
        self._counts[f"rejected_{reason}"] += 1
        return Verdict(False, reason, msg_id, stream, timestamp)

    def _reject(self, reason: str, msg_id: int | None) -> Verdict:
        self._counts[f"rejected_{reason}"] += 1
        return Verdict(False, reason, msg_id)

    # -- status ---------------------------------------------------------------------------------
    def stats(self) -> SigningStats:
        """A frozen snapshot of the counters (a method, like `Relay.stats()`)."""
        return SigningStats(**{**self._counts, "streams": len(self._streams)})

    def last_timestamp(self, stream: tuple[int, int, int]) -> int | None:
        """Last accepted timestamp of a (sysid, compid, link_id) stream, or None."""
        return self._streams.get(stream)
