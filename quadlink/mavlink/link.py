"""The MAVLink connection: a thin transport, pymavlink's generated codec, and the handshake.

Layers, outermost first:

- `Transport` (quadlink.mavlink.transport): bytes in and out of one socket or serial port
  (udpin, udpout, tcp, serial), non-blocking, selectable. No MAVLink there.
- `Link`: a transport plus a `pymavlink.dialects.v20.common.MAVLink` codec object (MAVLink 2,
  the `common` dialect, ARCHITECTURE.md). `send(msg)` packs and writes, `receive()` drains the
  transport and returns every decoded message it believes, so no blocking `recv_match` ever decides which
  messages the program sees. Every frame in both directions can be recorded
  to a `.tlog` (flightlog.TlogWriter).
- `connect(url, ...)`: opens the transport and waits for an autopilot heartbeat, with a timeout
  and an error that says what was (not) heard.

The codec is created directly from the v20 dialect module, so the protocol version does not
depend on the process-wide MAVLINK20 environment variable (which mavutil reads at import time).

Whom the link believes (`quadlink.mavlink.binding`): the vehicle it identified, bound to the
address its first valid (with a key: signed) heartbeat came from; frames from elsewhere or
from another system are dropped and counted (`Link.drops()`).

URLs (the pymavlink spellings):
    udpin:HOST:PORT   listen (default udpin:0.0.0.0:14540, PX4 SITL's offboard API port);
                      replies go to the bound vehicle (not, as in pymavlink, to whoever
                      sent last)
    udpout:HOST:PORT  send to HOST:PORT (we speak first: a heartbeat), listen on the reply
    udp:HOST:PORT     same as udpin
    tcp:HOST:PORT     TCP client
    DEVICE[,BAUD]     serial port, e.g. /dev/ttyACM0,57600 (default 57600 baud)
"""
from __future__ import annotations

import select
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from quadlink.mavlink.binding import SourceBinding, is_autopilot_heartbeat  # noqa: F401 (re-exported)
from quadlink.mavlink.signing import ACCEPT_SIGNED
from quadlink.mavlink.transport import (BadUrl, ConnectError, Endpoint, LinkError,  # noqa: F401
                                        SerialTransport, TcpTransport, Transport, UdpTransport,
                                        open_transport, parse_url)

COMPANION_SYSID = 245
COMPANION_COMPID = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
DEFAULT_URL = "udpin:0.0.0.0:14540"


# --------------------------------------------------------------------------- the link


@dataclass
class LinkStats:
    tx_msgs: int = 0
    rx_msgs: int = 0        # frames believed (passed every check, from the bound vehicle)
    rx_frames: int = 0      # frames decoded with a good CRC, believed or not
    rx_bytes: int = 0
    bad_frames: int = 0


class Link:
    """A transport and a MAVLink 2 codec. Records every frame to `tlog` when one is given.

    `binding` (a SourceBinding for `target_sysid`) decides which decoded frames are
    believed and, on udpin, where replies go. Its notices (bound, moved, a foreign sender
    ignored) and the unsigned-link warning collect in `notices` (text, level)."""

    def __init__(self, transport: Transport, *, sysid: int = COMPANION_SYSID,
                 compid: int = COMPANION_COMPID, tlog=None, clock=time.time,
                 target_sysid: int | None = None, monotonic=time.monotonic):
        self.transport = transport
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.tlog = tlog
        self.stats = LinkStats()
        self._clock = clock
        self._monotonic = monotonic
        self.binding = SourceBinding(target_sysid)
        self.notices = self.binding.notices

    @property
    def endpoint(self) -> Endpoint:
        return self.transport.endpoint

    def set_signing_key(self, secret_key: bytes, link_id: int = 0) -> None:
        """MAVLink 2 signing (quadlink.mavlink.signing): outgoing frames are signed; incoming frames
        are believed only if correctly signed (or a HEARTBEAT / RADIO_STATUS, the usual
        allow-list). Rejections are counted in `signing_rejected`."""
        from quadlink.mavlink.signing import SigningPolicy
        self.policy = SigningPolicy(secret_key)
        self.policy.attach(self.mav, link_id=link_id)
        self.binding.need_signed = True

    policy = None

    @property
    def signing_rejected(self) -> int:
        return self.policy.stats().rejected if self.policy is not None else 0

    def drops(self) -> dict:
        """Frames not believed, by cause (the flight's JSON carries this)."""
        b = self.binding.stats()
        return {"dropped_source": b.dropped_source, "dropped_signature": self.signing_rejected,
                "dropped_system": b.dropped_system, "dropped_before_bind": b.before_bind,
                "bad_frames": self.stats.bad_frames, "moves": b.moves,
                "bound_to": None if self.binding.source is None else list(self.binding.source)}

    def pop_notices(self) -> list[tuple[str, str]]:
        out = list(self.notices)
        self.notices.clear()
        return out

    def send(self, msg) -> bytes:
        buf = msg.pack(self.mav)
        self.transport.send(buf)
        self.stats.tx_msgs += 1
        if self.tlog is not None:
            self.tlog.write(buf, self._clock())
        return buf

    def receive(self) -> list:
        """Everything that has arrived and is believed, decoded, oldest first. Never blocks."""
        out = []
        binding, policy = self.binding, self.policy
        while True:
            data, source = self.transport.recvfrom()
            if not data:
                return out
            self.stats.rx_bytes += len(data)
            msgs = self.mav.parse_buffer(data)
            if isinstance(self.transport, UdpTransport) and self.mav.buf_len():
                # A datagram carries whole frames: a truncated one must not swallow the start
                # of the next datagram.
                self.mav.buf, self.mav.buf_index = bytearray(), 0
                self.mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
                self.mav.have_prefix_error = False
                self.stats.bad_frames += 1
            if not msgs:
                continue
            frames = []
            for m in msgs:
                if m.get_type() == "BAD_DATA" or isinstance(m, mavlink2.MAVLink_unknown):  # unknown id: CRC uncheckable
                    self.stats.bad_frames += 1
                    continue
                self.stats.rx_frames += 1
                if not binding.checks(source, m):
                    frames.append((m, None))
                elif policy is None:
                    frames.append((m, False))
                else:
                    verdict = policy.accept(m, time.time())
                    if verdict:
                        frames.append((m, verdict.reason == ACCEPT_SIGNED))
            believed = binding.admit(source, frames, self._monotonic())
            if getattr(self.transport, "multi_sender", False):
                self.transport.peer = binding.source
            for m in believed:
                self.stats.rx_msgs += 1
                if self.tlog is not None:
                    self.tlog.write(m.get_msgbuf(), self._clock())
                out.append(m)

    def wait(self, timeout_s: float) -> bool:
        """Block until data can be read or `timeout_s` passes. select.select, not epoll:
        it does not round sub-millisecond waits up to a whole millisecond (docs/performance.md)."""
        if timeout_s <= 0.0:
            return False
        try:
            r, _, _ = select.select([self.transport], [], [], timeout_s)
        except InterruptedError:
            return False
        return bool(r)

    def close(self) -> None:
        self.transport.close()
        if self.tlog is not None:
            self.tlog.close()


@dataclass(frozen=True, slots=True)
class VehicleIdentity:
    """Who answered: from the autopilot's first heartbeat."""

    sysid: int
    compid: int
    autopilot: int  # MAV_AUTOPILOT_*
    vehicle_type: int  # MAV_TYPE_*

    @property
    def autopilot_name(self) -> str:
        e = mavlink2.enums["MAV_AUTOPILOT"].get(self.autopilot)
        return e.name.replace("MAV_AUTOPILOT_", "") if e else str(self.autopilot)

    @property
    def type_name(self) -> str:
        e = mavlink2.enums["MAV_TYPE"].get(self.vehicle_type)
        return e.name.replace("MAV_TYPE_", "") if e else str(self.vehicle_type)


def companion_heartbeat():
    return mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
        mavlink2.MAV_STATE_ACTIVE, 3)


def connect(url: str, *, timeout_s: float = 5.0, tlog=None, target_sysid: int | None = None,
            on_message=None, signing_key: bytes | None = None,
            clock=time.monotonic) -> tuple[Link, VehicleIdentity, list]:
    """Open `url` and wait up to `timeout_s` for an autopilot heartbeat.

    Returns (link, identity, messages received so far). Raises BadUrl for a malformed URL and
    ConnectError with a message saying what was heard otherwise. We send our own heartbeat
    twice a second while waiting: on udpout and tcp the vehicle only learns where we are when
    we speak first ("every link replies to whoever last spoke to it")."""
    ep = parse_url(url)
    t0 = clock()
    transport = open_transport(ep, timeout_s)
    link = Link(transport, tlog=tlog, target_sysid=target_sysid)
    if signing_key is not None:
        link.set_signing_key(signing_key)  # before the first frame leaves
    else:
        link.notices.append((unsigned_warning(ep), "warn"))
    seen = []
    next_hb = t0
    try:
        while True:
            now = clock()
            if now >= next_hb:
                link.send(companion_heartbeat())
                if ep.kind != "udpin":
                    # Ask for a heartbeat rather than wait up to a second for the next one.
                    link.send(mavlink2.MAVLink_command_long_message(
                        0, 0, mavlink2.MAV_CMD_REQUEST_MESSAGE, 0, mavlink2.MAVLINK_MSG_ID_HEARTBEAT,
                        0, 0, 0, 0, 0, 0))
                next_hb = now + 0.5
            for m in link.receive():
                seen.append(m)
                if on_message is not None:
                    on_message(m)
            hb = link.binding.heartbeat
            if hb is not None:
                ident = VehicleIdentity(hb.get_srcSystem(), hb.get_srcComponent(), hb.autopilot, hb.type)
                return link, ident, seen
            if ep.kind == "udpout" and transport.refused and link.stats.rx_bytes == 0:
                # The kernel has the ICMP port-unreachable: waiting out the timeout would not
                # bring a heartbeat, only the same answer later.
                raise ConnectError(refused_reason(ep))
            if isinstance(transport, TcpTransport) and transport.closed_by_peer:
                raise ConnectError(f"tcp:{ep.host}:{ep.port} closed the connection before any autopilot heartbeat")
            if now - t0 >= timeout_s:
                raise ConnectError(_no_heartbeat_reason(ep, link, link.binding.heard, timeout_s))
            link.wait(min(0.05, max(0.0, next_hb - now), max(0.0, t0 + timeout_s - now)))
    except BaseException:
        link.close()
        raise


def unsigned_warning(ep: Endpoint) -> str:
    """What an unsigned link cannot tell apart, said once at connect."""
    if ep.kind == "udpin":
        who = ("frames from any other address than the vehicle's are ignored, but a sender that "
               "owns the vehicle's own address and port cannot be told apart from it")
    else:
        who = "anything that can send on this link can pose as the vehicle"
    return (f"unsigned MAVLink link: frames are not authenticated ({who}); sign the link "
            f"(--signing-key) where that matters")


def refused_reason(ep: Endpoint) -> str:
    return (f"nothing listening at {ep.host}:{ep.port} ({ep}: the port refused the first datagram, "
            f"ICMP port unreachable): start the autopilot first, or give its MAVLink port "
            f"(PX4 SITL and `quadlink sim` listen on udpout:HOST:14580; ArduPilot SITL: "
            f"tcp:HOST:5760)")


def _no_heartbeat_reason(ep: Endpoint, link: Link, heard: dict, timeout_s: float) -> str:
    st = link.stats
    within = f"within {timeout_s:.1f} s"
    if ep.kind == "udpout" and link.transport.refused and st.rx_bytes == 0:
        return refused_reason(ep)
    if st.rx_bytes == 0:
        if ep.kind == "udpin":
            return (f"no MAVLink traffic on {ep} {within}: nothing is sending to UDP port {ep.port}. "
                    f"Is the autopilot running and configured to send there (PX4 SITL sends its "
                    f"offboard link to 14540)? To reach a vehicle that waits to be spoken to, use "
                    f"udpout:HOST:PORT.")
        return (f"no data from {ep} {within}: is the autopilot running and is this its MAVLink port? "
                f"(a vehicle that signs does not answer unsigned frames: --signing-key)")
    if st.rx_frames == 0:
        return (f"received {st.rx_bytes} bytes on {ep} {within} but no valid MAVLink 2 frame "
                f"({st.bad_frames} bad): wrong baud rate, wrong protocol, or not a MAVLink port?")
    if link.policy is not None and (link.signing_rejected or any("unsigned" in h for h in heard.values())):
        return (f"no correctly signed autopilot heartbeat on {ep} {within} ({link.signing_rejected} "
                f"frames failed the signature check; heard {', '.join(heard.values()) or 'no heartbeat'}): "
                f"wrong --signing-key, or the autopilot does not sign?")
    if heard:
        return (f"heard MAVLink on {ep} from {', '.join(heard.values())} but no autopilot "
                f"heartbeat {within}")
    return f"MAVLink traffic on {ep} {within} but no heartbeat from an autopilot"
