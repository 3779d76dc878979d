"""The bundled vehicle on UDP: `SimVehicle` (no I/O) and `VehicleServer` (sockets, pacing).

`SimVehicle` composes Physics (1 kHz), the inner loops and the autopilot: every 4th physics
step (250 Hz) the autopilot's mode logic and failsafes run and the inner loops compute a new
command, held over the next four steps (zero-order hold). It can be stepped with no network.

`VehicleServer` is the thin outer layer, with the links of the personality's SITL:
- PX4 (ARCHITECTURE.md): link "api" binds api_bind_port (14580) and sends to api_remote_port
  (14540), link "gcs" binds gcs_bind_port (18570) and sends to gcs_remote_port (14550).
- ArduPilot (ArduCopter SITL): link "api" is MAVLink over TCP, a server on tcp_port (5760;
  one client at a time, a new connection replaces the old one), link "gcs" is UDP from
  udp_bind_port (any free port) to udp_remote_port (14550).
  The "api" UDP link replies to whoever last sent it a valid MAVLink frame (one peer, the
  companion). The "gcs" UDP link (both personalities) is multi-peer, as a GCS-facing link
  behind mavlink-router / MAVProxy outputs: every datagram goes to every peer heard within
  `UdpLink.PEER_TIMEOUT_S` (5 s; the most recently heard is never dropped, the default
  remote is the only peer until someone speaks, at most `UdpLink.MAX_PEERS` = 8, the least
  recently heard evicted). With signing, only authenticated frames make or refresh a peer.
  One pymavlink codec per link.
- real time (default) and --speed X: 4 ms of simulation per tick, ticks at absolute
  deadlines t0 + k * 4 ms / X; between ticks select.select waits on the sockets (sub-ms
  timeouts are honoured, PERF_NOTES.md), so an idle vehicle sleeps. A tick more than 0.25 s
  late resynchronises instead of bursting (counted).
- --lockstep: every received SET_ATTITUDE_TARGET / SET_POSITION_TARGET_LOCAL_NED /
  SET_ACTUATOR_CONTROL_TARGET (valid or not, any mode) advances the simulation by
  1/QL_LOCKSTEP_HZ, then the telemetry due in that period is sent once, plus ATTITUDE and
  LOCAL_POSITION_NED on the link the setpoint came from, all stamped with simulation time.
  After `lockstep_fallback_s` (1 s) of wall time without a setpoint it paces in real time
  until the next setpoint, so failsafes still fire.
- MAVLink 2 signing (optional, quadlink.mavlink.signing): outgoing frames signed; incoming frames
  that are unsigned, badly signed, replayed or too old are dropped and counted
  (quadlink.mavlink.signing.SigningPolicy: HEARTBEAT and RADIO_STATUS may come unsigned).
"""
from __future__ import annotations

import os
import select
import socket
import sys
import threading
import time
import traceback
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from quadlink.mavlink.signing import ACCEPT_ALLOWLISTED, SigningPolicy  # noqa: E402
from quadlink.base.stats import Distribution  # noqa: E402

from .autopilot import SETPOINT_MSG_TYPES, SEV_CRITICAL, Autopilot, VehicleState  # noqa: E402
from .inner import InnerLoops  # noqa: E402
from .physics import Physics  # noqa: E402
from .vehicle_config import CONTROL_RATE_HZ, PHYSICS_RATE_HZ, SimConfig  # noqa: E402

STEPS_PER_TICK = int(PHYSICS_RATE_HZ / CONTROL_RATE_HZ)  # 4
LOCKSTEP_FORCED = ("ATTITUDE", "LOCAL_POSITION_NED")
RESYNC_LATE_S = 0.25


class SimVehicle:
    """Physics + inner loops + autopilot, stepped in 1 ms steps. No sockets, no clock."""

    def __init__(self, cfg: SimConfig, unix_time_at_start_s: float = 0.0):
        self.cfg = cfg
        self.ap = Autopilot(cfg, unix_time_at_start_s)
        v = cfg.vehicle
        self.inner = InnerLoops(v.mass_kg, v.g_m_s2, v.kp_n_s2, v.cd_nm_s2, v.arm_m,
                                v.rotor_speed_max_rad_s, self.ap.gains)
        self._gains_version = self.ap.gains_version
        self.dt_s = 1.0 / PHYSICS_RATE_HZ
        self._new_physics()
        self.state = self._snapshot()
        self.handler_errors = 0
        self.last_error = ""

    def _new_physics(self) -> None:
        dist = self.cfg.disturbance() if self.cfg.disturbance_table is not None else None
        self.physics = Physics(self.cfg.vehicle, disturbance=dist, dt_s=self.dt_s, wind=self.cfg.wind())
        self.steps = 0

    @property
    def now(self) -> float:
        """Simulation time [s] from the step count (no accumulated rounding)."""
        return self.steps * self.dt_s

    def _snapshot(self) -> VehicleState:
        ph = self.physics
        return VehicleState(self.now, ph.x, ph.landed, ph.crash.reason if ph.crash else None,
                            ph.applied[0] / self.inner.thrust_max_n, self.inner.status)

    def handle(self, msg, link: str) -> None:
        try:
            self.ap.handle(msg, link, self.now, self.state)
        except Exception as e:  # a bug must not take the vehicle down: counted, said, kept
            self.handler_errors += 1
            self.last_error = f"{msg}\n{traceback.format_exc()}"
            self.ap.statustext(SEV_CRITICAL, f"Internal error on {msg.get_type()}: {e!r}"[:200])
        if self.ap.reboot_requested:
            self.ap.reboot()
            self.inner.reset()
            self._new_physics()
            self.state = self._snapshot()

    def advance(self, n_steps: int) -> None:
        ph = self.physics
        for _ in range(n_steps):
            if self.steps % STEPS_PER_TICK == 0:
                self._control()
            ph.step()
            self.steps += 1
        self.state = self._snapshot()

    def _control(self) -> None:
        ph = self.physics
        demand = self.ap.tick(self.now, self._snapshot())
        if self.ap.gains_version != self._gains_version:
            self.inner.set_gains(self.ap.gains)
            self._gains_version = self.ap.gains_version
        if demand is None:
            self.inner.reset()
            ph.set_command(0.0, 0.0, 0.0, 0.0)
            return
        thrust, m = self.inner.update(ph.x, demand, STEPS_PER_TICK * self.dt_s, ph.landed, ph.saturated)
        ph.set_command(thrust, m[0], m[1], m[2])

    def telemetry(self, force_link: str | None = None, force=()) -> None:
        self.ap.telemetry(self.now, self.state, force_link, force)

    def drain(self) -> list:
        return self.ap.drain()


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


class VehicleServer:
    """The vehicle on two UDP links. `run()` in the foreground, or `start()` a thread."""

    def __init__(self, cfg: SimConfig, *, speed: float = 1.0, lockstep: bool = False,
                 signing_key: bytes | None = None, on_status=None, clock=time.monotonic):
        if not (speed > 0.0 and speed < 1e6):
            raise ValueError(f"--speed must be a positive number, not {speed!r}")
        if lockstep and speed != 1.0:
            raise ValueError("--speed and --lockstep exclude each other")
        self.cfg = cfg
        self.speed = speed
        self.lockstep = lockstep
        self.on_status = on_status
        self.clock = clock
        self.vehicle = SimVehicle(cfg, time.time())
        self.links = make_links(cfg, signing_key)
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._stop = threading.Event()
        self._thread = None
        self._lock = threading.Lock()
        # measurements
        self.lateness_s = Distribution()  # constant memory over any run (quadlink.base.stats)
        self.ticks = 0
        self.resyncs = 0
        self.lockstep_steps = 0
        self.fallback_ticks = 0
        self.t_wall0 = None
        self.error: BaseException | None = None

    @property
    def ports(self) -> dict:
        return {name: link.port for name, link in self.links.items()}

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> "VehicleServer":
        self._thread = threading.Thread(target=self._run_thread, name="quadlink-sim", daemon=True)
        self._thread.start()
        return self

    def _run_thread(self) -> None:
        try:
            self.run()
        except BaseException as e:  # reported by stop(), never lost
            self.error = e

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None
        self.close()
        if self.error is not None:
            err, self.error = self.error, None
            raise RuntimeError(f"vehicle thread failed: {err!r}") from err

    def close(self) -> None:
        for link in self.links.values():
            link.close()
        for s in (self._wake_r, self._wake_w):
            try:
                s.close()
            except OSError:
                pass

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    # ------------------------------------------------------------------ the loop

    def run(self, duration_s: float | None = None) -> None:
        """Serve until stop() (or `duration_s` of wall time). KeyboardInterrupt propagates."""
        clock = self.clock
        veh = self.vehicle
        tick_wall = STEPS_PER_TICK / PHYSICS_RATE_HZ / self.speed
        fallback = self.cfg.timing.lockstep_fallback_s
        spin = self.cfg.timing.spin_s
        status_every = self.cfg.timing.status_interval_s
        t0 = self.t_wall0 = clock()
        end = t0 + duration_s if duration_s is not None else float("inf")
        next_deadline = t0
        last_sp = t0
        realtime_prev = not self.lockstep
        next_status = t0 + status_every
        status_mark = (t0, veh.now)
        with self._lock:  # the power-on telemetry (HEARTBEAT ...), even before a lockstep setpoint
            veh.telemetry()
            self._flush()
        while not self._stop.is_set():
            now_w = clock()
            if now_w >= end:
                break
            realtime = (not self.lockstep) or (now_w - last_sp > fallback)
            if realtime and not realtime_prev:
                next_deadline = now_w
            realtime_prev = realtime
            if realtime and now_w >= next_deadline:
                with self._lock:
                    veh.advance(STEPS_PER_TICK)
                    veh.telemetry()
                    self._flush()
                self.ticks += 1
                if self.lockstep:
                    self.fallback_ticks += 1
                self.lateness_s.add(now_w - next_deadline)
                next_deadline += tick_wall
                now_w = clock()
                if now_w - next_deadline > RESYNC_LATE_S:
                    self.resyncs += 1
                    next_deadline = now_w
            if now_w >= next_status:
                if self.on_status is not None:
                    self.on_status(self._status_line(now_w, status_mark))
                status_mark = (now_w, veh.now)
                next_status = now_w + status_every
            wake_at = min(next_deadline - spin if realtime else last_sp + fallback, next_status, end)
            timeout = max(0.0, wake_at - now_w)
            owner = {self._wake_r: None}
            for link in self.links.values():  # a TCP link's client comes and goes
                for sock in link.selectables():
                    owner[sock] = link
            try:
                readable, _, _ = select.select(list(owner), [], [], timeout)
            except InterruptedError:
                continue
            ready = []
            for sock in readable:
                link = owner[sock]
                if link is None:
                    try:
                        self._wake_r.recv(64)
                    except OSError:
                        pass
                elif link not in ready:
                    ready.append(link)
            for s in ready:
                for msg in s.receive():
                    with self._lock:
                        n_err = veh.handler_errors
                        veh.handle(msg, s.name)
                        if veh.handler_errors != n_err:
                            print(f"quadlink sim: internal error (vehicle kept running):\n{veh.last_error}",
                                  file=sys.stderr, flush=True)
                        if self.lockstep and msg.get_type() in SETPOINT_MSG_TYPES:
                            veh.advance(veh.ap.lockstep_steps)
                            veh.telemetry(s.name, LOCKSTEP_FORCED)
                            self.lockstep_steps += 1
                            last_sp = clock()
                        self._flush()
            if spin > 0.0 and realtime and not readable:
                while clock() < next_deadline:
                    pass

    def _flush(self) -> None:
        # one batch per link (UDP: one datagram per batch, see UdpLink.send_batch), in order
        per_link = {name: [] for name in self.links}
        for link_name, msg in self.vehicle.drain():
            if link_name is None:
                for out in per_link.values():
                    out.append(msg)
            else:
                per_link[link_name].append(msg)
        for name, out in per_link.items():
            if out:
                link = self.links[name]
                if link.kind == "udp":
                    link.send_batch(out)
                else:
                    for msg in out:
                        link.send(msg)

    # ------------------------------------------------------------------ reporting

    def pacing(self) -> dict:
        """Lateness of real-time ticks against their absolute deadlines [s] (quantiles to 2 %)."""
        lat = self.lateness_s
        if not len(lat):
            return {"ticks": self.ticks, "p50_s": 0.0, "p99_s": 0.0, "max_s": 0.0, "resyncs": self.resyncs}
        return {"ticks": self.ticks, "p50_s": lat.quantile(0.5), "p99_s": lat.quantile(0.99),
                "max_s": lat.max, "resyncs": self.resyncs}

    def _status_line(self, now_w: float, mark) -> str:
        w0, s0 = mark
        rtf = (self.vehicle.now - s0) / max(1e-9, now_w - w0)
        api, gcs = self.links["api"].stats, self.links["gcs"].stats
        p = self.pacing()
        extra = f" lockstep steps={self.lockstep_steps}" if self.lockstep else f" late p99={1e3 * p['p99_s']:.2f}ms"
        sig = ""
        if api.bad_signatures or gcs.bad_signatures:
            sig = f" badsig={api.bad_signatures + gcs.bad_signatures}"
        n_peers = len(getattr(self.links["gcs"], "peers", ()))
        peers = f" peers={n_peers}" if n_peers > 1 else ""
        return (f"{self.vehicle.ap.status_line()} x{rtf:.2f} "
                f"api rx/tx={api.rx_msgs}/{api.tx_msgs} gcs rx/tx={gcs.rx_msgs}/{gcs.tx_msgs}{peers}{extra}{sig}")
