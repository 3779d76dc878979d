"""Which sender a link believes: the vehicle it identified, and nobody else. Sans-I/O.

A UDP socket that listens (`udpin`) hears anyone who can reach its port. pymavlink's `udpin`
replies to whoever sent last, so one datagram claiming to be the vehicle, from any address,
redirects the setpoints. `SourceBinding` is fed what one datagram decoded to (each frame
already through the CRC and, with a key, the signature check), the datagram's source address
and `now`, and returns the frames to believe:

- Before the vehicle is identified nothing from a multi-sender socket is believed. The link binds to the source of the
  first valid heartbeat of an autopilot of the target system (any system when no target is
  given); with a key the heartbeat must be correctly signed, not merely allow-listed.
- Once bound, frames from any other address are dropped (`dropped_source`), and frames of
  another system from the bound address too (`dropped_system`).
- A move (the autopilot restarted and now sends from another port) is followed when the
  bound address has been quiet for `move_quiet_s` and the new address sends a valid
  heartbeat of the bound system (signed, with a key). While the vehicle keeps talking, no
  heartbeat from elsewhere moves the link: not even a correctly signed one forwarded by
  someone who can read the vehicle's traffic.

Without a key, anyone who can send from the vehicle's own address and port is the vehicle:
nothing on an unsigned link can tell them apart. Signing is the answer.

Point-to-point transports (a connected `udpout` socket, which the kernel lets hear only its
peer; TCP; serial) pass `source=None`: the system filter applies, there is nothing to move.
"""
from __future__ import annotations

import dataclasses
import time

from pymavlink.dialects.v20 import common as mavlink2

from quadlink.mavlink.signing import ACCEPT_SIGNED, SigningPolicy

MOVE_QUIET_S = 1.0          # the bound address silent this long before a move is followed
_NOTED_SOURCES_MAX = 4      # notices for the first few foreign addresses, then only counts

# Heartbeats from these are not an autopilot (GCS, other companions, gimbals, ...).
_NOT_AUTOPILOT_TYPES = frozenset({mavlink2.MAV_TYPE_GCS, mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
                                  mavlink2.MAV_TYPE_GIMBAL, mavlink2.MAV_TYPE_ADSB,
                                  mavlink2.MAV_TYPE_CAMERA})


def is_autopilot_heartbeat(msg) -> bool:
    return (msg.get_type() == "HEARTBEAT"
            and msg.autopilot != mavlink2.MAV_AUTOPILOT_INVALID
            and msg.type not in _NOT_AUTOPILOT_TYPES)


def format_source(source) -> str:
    return "the link's peer" if source is None else f"{source[0]}:{source[1]}"


@dataclasses.dataclass(frozen=True, slots=True)
class BindingStats:
    dropped_source: int = 0     # frames from an address other than the bound one
    dropped_system: int = 0     # frames of another system, from the bound address
    before_bind: int = 0        # frames before the vehicle was identified (not believed)
    moves: int = 0              # moves followed (each also a notice)


class SourceBinding:
    """The bound (address, system) of one link; `admit` decides per datagram.

    `frames` is a list of (message, signed) pairs: `signed` is true for a frame that passed
    the signature check, false for one let through by the unsigned allow-list or on a link
    without a key, None for one not checked at all (`checks` said no). `need_signed`
    (a key is set) makes only signed heartbeats bind or move the link. Notices (text, level)
    collect in `notices` for the caller to print."""

    def __init__(self, target_sysid: int | None = None, *, need_signed: bool = False,
                 move_quiet_s: float = MOVE_QUIET_S):
        if not move_quiet_s >= 0.0:
            raise ValueError(f"move_quiet_s must be >= 0 seconds, not {move_quiet_s!r}")
        self.target_sysid = target_sysid
        self.need_signed = need_signed
        self.move_quiet_s = float(move_quiet_s)
        self.source = None          # the bound address (None: unbound, or point-to-point)
        self.sysid: int | None = None
        self.heartbeat = None       # the heartbeat that bound (or last moved) the link
        self.heard: dict[int, str] = {}   # systems heard before binding, for error messages
        self.notices: list[tuple[str, str]] = []
        self._last_rx = None        # `now` of the last frame believed
        self._noted: set = set()
        self._counts = {f.name: 0 for f in dataclasses.fields(BindingStats)}

    @property
    def bound(self) -> bool:
        return self.sysid is not None

    def checks(self, source, msg) -> bool:
        """Whether a frame from `source` is worth a signature check. From an address that is
        not the bound one only heartbeats are: the rest is dropped unread, so a forged or
        forwarded frame from elsewhere never touches the signing state (its replay table).
        On a point-to-point link (`source` None) every frame is."""
        return (source is None or (self.sysid is not None and source == self.source)
                or msg.get_type() == "HEARTBEAT")

    def stats(self) -> BindingStats:
        return BindingStats(**self._counts)

    def admit(self, source, frames, now: float) -> list:
        """The messages of one datagram (or one read of a stream) to believe."""
        if not frames:
            return []
        if self.sysid is None:
            hb = self._binding_heartbeat(frames, self.target_sysid)
            if hb is None and source is None:
                # Point to point: only the peer can be speaking, so nothing to bind yet; its
                # frames before the first heartbeat are believed, as they always were.
                self._note_heard(frames)
                return [m for m, signed in frames if signed is not None]
            if hb is None:
                self._note_heard(frames)
                self._counts["before_bind"] += len(frames)
                return []
            self.sysid, self.source, self.heartbeat = hb.get_srcSystem(), source, hb
            frames = self._checked(frames, "before_bind")
            auth = "signed heartbeat" if self.need_signed else "heartbeat (unsigned: not authenticated)"
            self.notices.append((f"link bound to system {self.sysid} at {format_source(source)} "
                                 f"(first {auth}); other senders are ignored", "info"))
        elif source != self.source:
            hb = self._binding_heartbeat(frames, self.sysid)
            quiet_s = now - self._last_rx if self._last_rx is not None else float("inf")
            if hb is None or quiet_s < self.move_quiet_s:
                self._counts["dropped_source"] += len(frames)
                self._note_foreign(source, hb is not None)
                return []
            old, self.source, self.heartbeat = self.source, source, hb
            frames = self._checked(frames, "dropped_source")
            self._counts["moves"] += 1
            self.notices.append((f"system {self.sysid} moved from {format_source(old)} to "
                                 f"{format_source(source)} (quiet {quiet_s:.1f} s, then a "
                                 f"{'signed ' if self.need_signed else ''}heartbeat from the new "
                                 f"address): following it", "warn"))
        out = []
        for m, signed in frames:
            if signed is None:            # read as from a stranger: never believed
                self._counts["dropped_source"] += 1
            elif m.get_srcSystem() == self.sysid:
                out.append(m)
            else:
                self._counts["dropped_system"] += 1
        if out:
            self._last_rx = now
        return out

    def _checked(self, frames, counter: str) -> list:
        """The frames of a binding datagram that were checked; the rest were read before the
        source was trusted and are dropped."""
        kept = [(m, s) for m, s in frames if s is not None]
        self._counts[counter] += len(frames) - len(kept)
        return kept

    def _binding_heartbeat(self, frames, sysid):
        for m, signed in frames:
            if (signed is not None and is_autopilot_heartbeat(m)
                    and (sysid is None or m.get_srcSystem() == sysid)
                    and (signed or not self.need_signed)):
                return m
        return None

    def _note_heard(self, frames) -> None:
        for m, signed in frames:
            if m.get_type() == "HEARTBEAT" and signed is not None:
                s = m.get_srcSystem()
                why = ("" if signed or not self.need_signed or not is_autopilot_heartbeat(m)
                       else ", unsigned")
                self.heard.setdefault(s, f"system {s} (type {m.type}, autopilot {m.autopilot}{why})")

    def _note_foreign(self, source, claims_vehicle: bool) -> None:
        if source in self._noted or len(self._noted) >= _NOTED_SOURCES_MAX:
            return
        self._noted.add(source)
        what = "a heartbeat of the vehicle's system" if claims_vehicle else "MAVLink"
        more = (" (further addresses are only counted)" if len(self._noted) == _NOTED_SOURCES_MAX
                else "")
        self.notices.append((f"ignoring {what} from {format_source(source)}: the vehicle is at "
                             f"{format_source(self.source)}{more}", "warn"))


# ------------------------------------------------------------------------------ byte relays

class DatagramGate:
    """The same rule for a relay that forwards bytes without decoding them: which address
    is "the companion" on its listen socket. Sans-I/O: `admit(datagram, source, now)`.

    Without a key the first sender is the companion (the relay need not speak MAVLink to
    forward it); with a key, the first sender of a correctly signed HEARTBEAT. After that,
    datagrams from any other address are refused (`ignored`), except a move: the bound
    address quiet for `move_quiet_s`, then a datagram from the new one carrying a valid
    HEARTBEAT (CRC checked; signed with a key) of the companion's system. The key is used
    only to verify; the relay never signs or alters a byte."""

    def __init__(self, *, key: bytes | None = None, move_quiet_s: float = MOVE_QUIET_S):
        self._policy = SigningPolicy(key) if key is not None else None
        self._parser = mavlink2.MAVLink(None)
        self._parser.robust_parsing = True
        self.move_quiet_s = float(move_quiet_s)
        self.source = None
        self.sysid: int | None = None     # the companion's, from its heartbeats
        self.moves = 0
        self.ignored = 0
        self.notices: list[tuple[str, str]] = []
        self._last_rx = None

    def admit(self, data: bytes, source, now: float, unix_s: float | None = None) -> bool:
        if self.source is None:
            if self._policy is None:
                self.sysid = _peek_heartbeat_sysid(data)
            else:
                hb = self._heartbeat(data, None, unix_s)
                if hb is None:
                    self.ignored += 1
                    return False
                self.sysid = hb.get_srcSystem()
            self.source, self._last_rx = source, now
            return True
        if source == self.source:
            if self.sysid is None:
                self.sysid = _peek_heartbeat_sysid(data)
            self._last_rx = now
            return True
        if now - self._last_rx >= self.move_quiet_s and self._heartbeat(data, self.sysid, unix_s):
            self.notices.append((f"companion moved from {format_source(self.source)} to "
                                 f"{format_source(source)}: following it", "warn"))
            self.source, self._last_rx = source, now
            self.moves += 1
            return True
        self.ignored += 1
        return False

    def _heartbeat(self, data: bytes, sysid, unix_s):
        """A valid HEARTBEAT in `data` (of `sysid` when given; signed with a key), or None."""
        if not data or data[0] not in (0xFD, 0xFE):
            return None
        p = self._parser
        try:
            msgs = p.parse_buffer(data) or []
        except Exception:   # pymavlink raises on some malformed input even when robust
            msgs = []
        p.buf, p.buf_index = bytearray(), 0
        p.expected_length = mavlink2.HEADER_LEN_V1 + 2
        p.have_prefix_error = False
        for m in msgs:
            if m.get_type() != "HEARTBEAT" or (sysid is not None and m.get_srcSystem() != sysid):
                continue
            if self._policy is None:
                return m
            verdict = self._policy.accept(m, time.time() if unix_s is None else unix_s)
            if verdict.reason == ACCEPT_SIGNED:
                return m
        return None


def _peek_heartbeat_sysid(data: bytes) -> int | None:
    """The system id of a HEARTBEAT at the start of `data`, from the header alone (cheap
    enough for every datagram; nothing is believed from it but whose heartbeats to expect)."""
    if len(data) >= 10 and data[0] == 0xFD and data[7:10] == b"\0\0\0":
        return data[5]
    if len(data) >= 6 and data[0] == 0xFE and data[5] == 0:
        return data[3]
    return None
