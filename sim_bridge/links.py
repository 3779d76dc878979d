"""The vehicle's MAVLink transports: `UdpLink` (PX4 SITL's UDP links; single-peer or
multi-peer) and `TcpLink` (ArduPilot SITL's TCP server), and `make_links` for a personality.

The "api" UDP link replies to whoever last sent it a valid MAVLink frame (one peer, the
companion). The "gcs" UDP link (both personalities) is multi-peer, as a GCS-facing link
behind mavlink-router / MAVProxy outputs: every datagram goes to every peer heard within
`UdpLink.PEER_TIMEOUT_S` (5 s; the most recently heard is never dropped, the default remote
is the only peer until someone speaks, at most `UdpLink.MAX_PEERS` = 8, the least recently
heard evicted). With signing, only authenticated frames make or refresh a peer. One
pymavlink codec per link.

MAVLink 2 signing (optional, quadlink.mavlink.signing): outgoing frames signed; incoming
frames that are unsigned, badly signed, replayed or too old are dropped and counted
(quadlink.mavlink.signing.SigningPolicy: HEARTBEAT and RADIO_STATUS may come unsigned).
"""
from __future__ import annotations

import os
import socket
import time
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from quadlink.mavlink.signing import ACCEPT_ALLOWLISTED, SigningPolicy  # noqa: E402

from .vehicle_config import SimConfig  # noqa: E402

# UDP datagrams the vehicle sends: whole MAVLink frames up to this size (Ethernet MTU 1500
# less IP/UDP headers and headroom), so nothing is fragmented on a real network.
DATAGRAM_MAX = 1200


@dataclass
class LinkStats:
    rx_datagrams: int = 0
    rx_msgs: int = 0
    tx_msgs: int = 0
    bad_frames: int = 0
    bad_signatures: int = 0
    send_errors: int = 0
    # multi-peer UDP link ("gcs"): peers added, dropped after PEER_TIMEOUT_S of silence,
    # and dropped because the table was full
    peers_added: int = 0
    peers_expired: int = 0
    peers_evicted: int = 0


def discard_partial_frame(mav) -> bool:
    """A UDP datagram carries whole frames: drop what is left of a truncated one, so that it
    cannot swallow the start of the next datagram (one truncated datagram used to cost the
    next two valid ones). True if something was dropped."""
    if mav.buf_len() == 0:
        return False
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = mavlink.HEADER_LEN_V1 + 2
    mav.have_prefix_error = False
    return True


class UdpLink:
    """One bound UDP socket and one MAVLink 2 codec; replies to the last valid sender, or, with
    `multi_peer`, to every peer heard within `peer_timeout_s`.

    Multi-peer: `peers` maps address -> wall time (time.monotonic) it last sent a valid,
    authenticated frame, least recently heard first. Each datagram is sent once to each peer.
    A peer silent for `peer_timeout_s` is dropped, except the most recently heard (`peer`),
    so one client behaves as on a single-peer link; before anyone speaks the default remote is
    the only destination. At most `max_peers`: a new one evicts the least recently heard."""

    kind = "udp"
    PEER_TIMEOUT_S = 5.0   # ground stations heartbeat at 1 Hz
    MAX_PEERS = 8

    def __init__(self, name: str, bind: tuple[str, int], remote: tuple[str, int],
                 sysid: int, compid: int, signing_key: bytes | None = None, link_id: int = 0,
                 *, multi_peer: bool = False, peer_timeout_s: float = PEER_TIMEOUT_S,
                 max_peers: int = MAX_PEERS):
        if not (peer_timeout_s > 0.0 and max_peers >= 1):
            raise ValueError(f"peer_timeout_s must be > 0 and max_peers >= 1, not {peer_timeout_s!r}, {max_peers!r}")
        self.name = name
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        try:
            self.sock.bind(bind)
        except OSError as e:
            self.sock.close()
            raise OSError(e.errno, f"{name} link cannot bind {bind[0]}:{bind[1]}: {e.strerror} "
                                   f"(another vehicle or PX4 SITL running? use other ports)") from None
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.peer = remote  # the most recently heard peer (the default remote until then)
        self.multi_peer = multi_peer
        self.peer_timeout_s = peer_timeout_s
        self.max_peers = max_peers
        self.peers: dict = {}  # multi-peer: address -> time.monotonic() last heard, oldest first
        self._fanout = None    # tuple of destinations while more than one peer is live, else None
        self._prune_at = float("inf")
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.stats = LinkStats()
        self.signing = None
        if signing_key is not None:
            self.signing = SigningPolicy(signing_key)
            self.signing.attach(self.mav, link_id=link_id, now_s=time.time())

    # ------------------------------------------------ peers (multi-peer only)

    def _heard(self, addr, now: float) -> None:
        peers = self.peers
        if addr in peers:
            del peers[addr]  # re-inserted last: the dict stays ordered least recently heard first
        else:
            self.stats.peers_added += 1
            if len(peers) >= self.max_peers:
                del peers[next(iter(peers))]
                self.stats.peers_evicted += 1
        peers[addr] = now
        self.peer = addr
        self._prune(now)

    def _prune(self, now: float) -> None:
        """Drop the peers silent for peer_timeout_s (never the most recent); recompute the
        destinations."""
        cutoff = now - self.peer_timeout_s
        peers = self.peers
        for addr in [a for a, t in peers.items() if t < cutoff and a != self.peer]:
            del peers[addr]
            self.stats.peers_expired += 1
        if len(peers) > 1:
            self._fanout = tuple(peers)
            self._prune_at = min(peers.values()) + self.peer_timeout_s
        else:
            self._fanout, self._prune_at = None, float("inf")

    def fileno(self) -> int:
        return self.sock.fileno()

    def selectables(self) -> list:
        return [self.sock]

    def send(self, msg) -> None:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self._send_datagram((buf,))

    def send_batch(self, msgs) -> None:
        """`send` each, but whole frames packed together into datagrams of at most
        DATAGRAM_MAX bytes, as PX4's mavlink module does: each datagram wakes the peer, and
        on these VMs a wake-up across cores costs ~100 us of the sender's sendto."""
        batch, size = [], 0
        for msg in msgs:
            buf = msg.pack(self.mav)
            self.mav.seq = (self.mav.seq + 1) % 256
            if batch and size + len(buf) > DATAGRAM_MAX:
                self._send_datagram(batch)
                batch, size = [], 0
            batch.append(buf)
            size += len(buf)
        if batch:
            self._send_datagram(batch)

    def _send_datagram(self, frames) -> None:
        """tx_msgs counts frames per destination; a failed sendto is one send error (full
        buffer, unreachable: a lost datagram, as on any UDP link)."""
        data = b"".join(frames)
        fanout = self._fanout  # None: one destination (always on a single-peer link)
        if fanout is not None:
            now = time.monotonic()
            if now >= self._prune_at:  # a peer may have gone silent: expire it first
                self._prune(now)
                fanout = self._fanout
        if fanout is None:
            try:
                self.sock.sendto(data, self.peer)
                self.stats.tx_msgs += len(frames)
            except OSError:
                self.stats.send_errors += 1
            return
        for dest in fanout:
            try:
                self.sock.sendto(data, dest)
                self.stats.tx_msgs += len(frames)
            except OSError:
                self.stats.send_errors += 1

    def receive(self) -> list:
        out = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:
                self.stats.send_errors += 1  # an ICMP error from an earlier send
                continue
            self.stats.rx_datagrams += 1
            valid = 0
            for m in self.mav.parse_buffer(data) or []:
                if m.get_type() == "BAD_DATA" or isinstance(m, mavlink.MAVLink_unknown):  # unknown id: its CRC cannot be checked
                    self.stats.bad_frames += 1
                    continue
                if self.signing is not None:
                    verdict = self.signing.accept(m, time.time())
                    if not verdict:
                        self.stats.bad_signatures += 1
                        continue
                    if verdict.reason == ACCEPT_ALLOWLISTED:
                        # Unauthenticated (an unsigned HEARTBEAT): believed, but it must not
                        # redirect the link's replies to whoever sent it (link hijack).
                        out.append(m)
                        self.stats.rx_msgs += 1
                        continue
                valid += 1
                out.append(m)
            if discard_partial_frame(self.mav):
                self.stats.bad_frames += 1
            if valid:
                self.stats.rx_msgs += valid
                if self.multi_peer:
                    self._heard(addr, time.monotonic())
                else:
                    self.peer = addr

    def close(self) -> None:
        self.sock.close()


class TcpLink:
    """MAVLink over TCP as ArduPilot SITL serves it: a listening socket, one client at a time
    (a new connection replaces the old one), one MAVLink 2 codec whose parser keeps partial
    frames across reads. Output is dropped while no client is connected; a client that stops
    reading is dropped once MAX_BACKLOG bytes are waiting."""

    kind = "tcp"
    MAX_BACKLOG = 1 << 22

    def __init__(self, name: str, bind: tuple[str, int], sysid: int, compid: int,
                 signing_key: bytes | None = None, link_id: int = 0):
        self.name = name
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.listener.bind(bind)
            self.listener.listen(4)
        except OSError as e:
            self.listener.close()
            raise OSError(e.errno, f"{name} link cannot listen on TCP {bind[0]}:{bind[1]}: {e.strerror} "
                                   f"(another vehicle or ArduPilot SITL running? use another --tcp-port)") from None
        self.listener.setblocking(False)
        self.port = self.listener.getsockname()[1]
        self.client: socket.socket | None = None
        self.peer = None
        self._out = bytearray()
        self._signing_key, self._link_id = signing_key, link_id
        self._sysid, self._compid = sysid, compid
        self.stats = LinkStats()
        self.connections = 0
        self._new_codec()

    def _new_codec(self) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=self._sysid, srcComponent=self._compid)
        self.mav.robust_parsing = True
        self.signing = None
        if self._signing_key is not None:
            self.signing = SigningPolicy(self._signing_key)
            self.signing.attach(self.mav, link_id=self._link_id, now_s=time.time())

    def selectables(self) -> list:
        return [self.listener] if self.client is None else [self.listener, self.client]

    def _drop_client(self) -> None:
        if self.client is not None:
            try:
                self.client.close()
            except OSError:
                pass
        self.client, self.peer = None, None
        self._out.clear()

    def _accept(self) -> None:
        while True:
            try:
                conn, addr = self.listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            self._drop_client()
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # lockstep round trips
            self.client, self.peer = conn, addr
            self.connections += 1
            self._new_codec()  # a new stream: no half frame of the old one

    def send(self, msg) -> None:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        if self.client is None:
            return  # nobody connected: as a serial port with nothing on it
        if len(self._out) + len(buf) > self.MAX_BACKLOG:
            self.stats.send_errors += 1
            self._drop_client()
            return
        self._out += buf
        self.stats.tx_msgs += 1
        self._flush()

    def _flush(self) -> None:
        while self._out and self.client is not None:
            try:
                n = self.client.send(self._out)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self.stats.send_errors += 1
                self._drop_client()
                return
            del self._out[:n]

    def receive(self) -> list:
        self._accept()
        out = []
        while self.client is not None:
            try:
                data = self.client.recv(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self._drop_client()
                break
            if not data:  # the client closed
                self._drop_client()
                break
            self.stats.rx_datagrams += 1
            for m in self.mav.parse_buffer(data) or []:
                if m.get_type() == "BAD_DATA" or isinstance(m, mavlink.MAVLink_unknown):  # unknown id: its CRC cannot be checked
                    self.stats.bad_frames += 1
                    continue
                if self.signing is not None and not self.signing.accept(m, time.time()):
                    self.stats.bad_signatures += 1
                    continue
                self.stats.rx_msgs += 1
                out.append(m)
        self._flush()
        return out

    def close(self) -> None:
        self._drop_client()
        self.listener.close()


def make_links(cfg: SimConfig, signing_key: bytes | None) -> dict:
    """The personality's links, bound (closed again if one of them cannot bind)."""
    lk, ident = cfg.links, cfg.identity
    ids = (ident.system_id, ident.component_id)
    if cfg.autopilot == "ardupilot":
        specs = (("api", lambda: TcpLink("api", (lk.bind_host, lk.tcp_port), *ids, signing_key, 0)),
                 ("gcs", lambda: UdpLink("gcs", (lk.bind_host, lk.udp_bind_port),
                                         (lk.remote_host, lk.udp_remote_port), *ids, signing_key, 1,
                                         multi_peer=True)))
    else:
        specs = (("api", lambda: UdpLink("api", (lk.bind_host, lk.api_bind_port),
                                         (lk.remote_host, lk.api_remote_port), *ids, signing_key, 0)),
                 ("gcs", lambda: UdpLink("gcs", (lk.bind_host, lk.gcs_bind_port),
                                         (lk.remote_host, lk.gcs_remote_port), *ids, signing_key, 1,
                                         multi_peer=True)))
    links = {}
    try:
        for name, make in specs:
            links[name] = make()
    except OSError:
        for link in links.values():
            link.close()
        raise
    return links
