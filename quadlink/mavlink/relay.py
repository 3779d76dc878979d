"""Fault-injecting UDP relay between a companion and a vehicle.

    companion --> [listen socket] relay [vehicle-side socket] --> vehicle (`to`)
    companion <-- [listen socket]       [vehicle-side socket] <-- vehicle

The companion's datagrams go to the vehicle from a second socket on an OS-chosen port, so a
vehicle that "replies to whoever last spoke" (PX4 SITL, the bundled vehicle) answers the
relay; the vehicle's datagrams go back to the companion. Nothing is ever sent anywhere but
those two addresses, and each side has one sender:

- the vehicle side hears only `to` (datagrams from anyone else are ignored and counted);
- the listen side is bound to the companion by `binding.DatagramGate`: the first sender
  (with `signing_key`: the first whose HEARTBEAT is correctly signed); datagrams from
  other addresses are ignored and counted, and the companion is followed to a new address
  only after its old one has been quiet for `move_quiet_s` and the new one sends a valid
  (with a key: signed) heartbeat of the companion's system.

Without a key, whoever speaks first to the listen port is the companion: bind it to
127.0.0.1. The relay forwards bytes: it never signs or alters MAVLink (the key only
verifies heartbeats), so it is transparent to MAVLink 2 signing (a replayed or duplicated
signed frame is the receiver's problem, which is the point of testing through it).

The faults are `quadlink.mavlink.faults` (`FaultSpec`, and `FaultPipeline`, the sans-I/O part
the tests drive with a fake clock); `Relay` is the thin socket layer, one thread, one
`select.select` loop.
"""
from __future__ import annotations

import dataclasses
import errno
import ipaddress
import random
import secrets
import select
import socket
import threading
import time
from typing import Callable

from quadlink.base.config import ConfigError
from quadlink.base.stats import Distribution
from quadlink.mavlink.binding import MOVE_QUIET_S, DatagramGate
from quadlink.mavlink.faults import (NO_FAULTS, FaultPipeline, FaultSpec,  # noqa: F401 (re-exported)
                                     parse_outage)

TO_VEHICLE = "to_vehicle"
TO_COMPANION = "to_companion"
DIRECTIONS = (TO_VEHICLE, TO_COMPANION)

MAX_DATAGRAM_B = 65535
_BATCH = 256                     # datagrams drained per socket before timers are serviced
_RECV_BUFFER_B = 4 << 20


class RelayError(ConfigError):
    """The relay cannot start as configured; `which` is 'listen' or 'to'."""

    def __init__(self, message: str, which: str):
        super().__init__(message)
        self.which = which


# ---------------------------------------------------------------------------------------------
# configuration

@dataclasses.dataclass(frozen=True)
class RelayConfig:
    listen: tuple[str, int]           # where the companion sends; port 0: OS-chosen
    to: tuple[str, int]               # the vehicle
    to_vehicle: FaultSpec = NO_FAULTS
    to_companion: FaultSpec = NO_FAULTS
    seed: int | None = None           # None: a random seed, reported in the stats
    signing_key: bytes | None = None  # verifies the companion's heartbeats (never signs)
    move_quiet_s: float = MOVE_QUIET_S   # the companion silent this long before a move

    def __post_init__(self):
        for name in ("listen", "to"):
            value = getattr(self, name)
            if isinstance(value, str):
                value = parse_hostport(value, name, allow_port_zero=(name == "listen"))
            host, port = value
            if not (isinstance(port, int) and (0 if name == "listen" else 1) <= port <= 65535):
                raise ConfigError(f"{name} port must be an integer in "
                                  f"{0 if name == 'listen' else 1}..65535, not {port!r}")
            object.__setattr__(self, name, (str(host), port))
        for name in DIRECTIONS:
            if not isinstance(getattr(self, name), FaultSpec):
                raise ConfigError(f"{name} must be a FaultSpec, not {type(getattr(self, name)).__name__}")
        if self.seed is not None and (isinstance(self.seed, bool) or not isinstance(self.seed, int)):
            raise ConfigError(f"seed must be an integer, not {self.seed!r}")
        if self.signing_key is not None and len(bytes(self.signing_key)) != 32:
            raise ConfigError(f"signing_key must be 32 bytes, not {len(bytes(self.signing_key))}")
        q = self.move_quiet_s
        if isinstance(q, bool) or not isinstance(q, (int, float)) or not 0.0 <= q < float("inf"):
            raise ConfigError(f"move_quiet_s must be a finite number of seconds >= 0, not {q!r}")

    @classmethod
    def symmetric(cls, listen, to, faults: FaultSpec = NO_FAULTS, *, directions=DIRECTIONS,
                  seed: int | None = None, **kw) -> "RelayConfig":
        """The same faults on each direction in `directions`, none on the other."""
        unknown = set(directions) - set(DIRECTIONS)
        if unknown:
            raise ConfigError(f"unknown direction {sorted(unknown)[0]!r}; valid: {', '.join(DIRECTIONS)}")
        return cls(listen=listen, to=to, seed=seed, **kw,
                   to_vehicle=faults if TO_VEHICLE in directions else NO_FAULTS,
                   to_companion=faults if TO_COMPANION in directions else NO_FAULTS)


def parse_hostport(text: str, name: str = "address", *, allow_port_zero: bool = False) -> tuple[str, int]:
    """'HOST:PORT' (IPv4 address or host name) -> (host, port)."""
    example = "127.0.0.1:14540"
    if not isinstance(text, str) or ":" not in text:
        raise ConfigError(f"{name} {text!r} is not HOST:PORT, e.g. {example}")
    host, _, port_text = text.rpartition(":")
    if not host or ":" in host or host.startswith("["):
        raise ConfigError(f"{name} {text!r} is not HOST:PORT with an IPv4 address or host name "
                          f"(IPv6 is not supported), e.g. {example}")
    try:
        port = int(port_text, 10)
    except ValueError:
        raise ConfigError(f"{name} {text!r}: port {port_text!r} is not a number, e.g. {example}") from None
    low = 0 if allow_port_zero else 1
    if not low <= port <= 65535:
        raise ConfigError(f"{name} {text!r}: port must be in {low}..65535"
                          + (" (0 lets the OS choose)" if allow_port_zero else ""))
    return host, port



# ---------------------------------------------------------------------------------------------
# statistics

@dataclasses.dataclass(frozen=True)
class Lateness:
    """How late delayed datagrams were released [us] (quantiles to 2 %); None before any."""
    n: int = 0
    min_us: float | None = None      # < 0 would be a datagram released early
    p50_us: float | None = None
    p90_us: float | None = None
    max_us: float | None = None

    @classmethod
    def of(cls, d: Distribution | None) -> "Lateness":
        if d is None or not d.n:
            return cls()
        return cls(n=d.n, min_us=1e6 * d.min, p50_us=1e6 * d.quantile(0.5),
                   p90_us=1e6 * d.quantile(0.9), max_us=1e6 * d.max)

    def text(self) -> str:
        if not self.n:
            return "-"
        return f"{self.p50_us:.0f}/{self.p90_us:.0f}/{self.max_us:.0f}"


@dataclasses.dataclass(frozen=True)
class DirectionStats:
    received: int = 0        # datagrams that arrived for this direction
    forwarded: int = 0       # datagrams sent on (duplicates count twice)
    dropped_loss: int = 0
    dropped_outage: int = 0
    duplicated: int = 0      # datagrams sent twice
    reordered: int = 0       # swaps made
    delayed: int = 0         # datagrams held for a delay > 0
    in_flight: int = 0       # queued (delay, reorder hold) at the time of the snapshot
    send_errors: int = 0     # sendto failed (the datagram is lost)
    unroutable: int = 0      # vehicle datagrams before any companion spoke (dropped)
    ignored: int = 0         # from a stranger: not the vehicle (vehicle side), not the
                             # companion (listen side); never forwarded
    release_late: Lateness = Lateness()      # release time - deadline, delayed datagrams
    release_late_own: Lateness = Lateness()  # the same less the OS waking the relay late

    @property
    def dropped(self) -> int:
        return self.dropped_loss + self.dropped_outage


@dataclasses.dataclass(frozen=True)
class RelayStats:
    elapsed_s: float
    seed: int
    listen: tuple[str, int] | None
    companion: tuple[str, int] | None       # the address the listen side is bound to
    companion_moves: int                    # times the companion was followed elsewhere
    to_vehicle: DirectionStats
    to_companion: DirectionStats

    def progress_line(self) -> str:
        def one(label, d):
            return (f"{label} fwd {d.forwarded} drop {d.dropped} dup {d.duplicated} "
                    f"reord {d.reordered} delayed {d.delayed}")
        return (f"{self.elapsed_s:7.1f} s | {one('to vehicle:', self.to_vehicle)} | "
                f"{one('to companion:', self.to_companion)}")

    def summary(self) -> str:
        rows = [("received", "received"), ("forwarded", "forwarded"), ("dropped (loss)", "dropped_loss"),
                ("dropped (outage)", "dropped_outage"), ("duplicated", "duplicated"),
                ("reordered", "reordered"), ("delayed", "delayed"), ("in flight at stop", "in_flight"),
                ("send errors", "send_errors"), ("unroutable", "unroutable"),
                ("ignored (stranger)", "ignored")]
        lines = [f"relay stats after {self.elapsed_s:.1f} s (seed {self.seed})",
                 f"  {'':22}{'to vehicle':>12}{'to companion':>14}"]
        for label, field in rows:
            lines.append(f"  {label:22}{getattr(self.to_vehicle, field):>12}"
                         f"{getattr(self.to_companion, field):>14}")
        for label, field in (("late p50/p90/max us", "release_late"), ("  of it the relay's", "release_late_own")):
            lines.append(f"  {label:22}{getattr(self.to_vehicle, field).text():>12}"
                         f"{getattr(self.to_companion, field).text():>14}")
        return "\n".join(lines)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


# ---------------------------------------------------------------------------------------------
# one direction's faults, sans-I/O


# ---------------------------------------------------------------------------------------------
# the socket layer

class _IoCounts:
    __slots__ = ("received", "forwarded", "send_errors", "unroutable", "ignored")

    def __init__(self):
        self.received = self.forwarded = self.send_errors = self.unroutable = self.ignored = 0


def _resolve(host: str, port: int, which: str) -> tuple[str, int]:
    try:
        infos = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
    except socket.gaierror as e:
        raise RelayError(f"{host}:{port}: cannot resolve host {host!r} ({e.strerror}); give an "
                         "IPv4 address such as 127.0.0.1", which) from None
    return infos[0][4][0], infos[0][4][1]


class Relay:
    """The relay as an object: `with Relay(cfg) as r: ...` or `r.start(); ...; r.stop()`.

    Sockets are opened by `start()`, not by the constructor; `listen_address` is known after
    it (useful with port 0). `stats()` may be called from any thread at any time.
    """

    def __init__(self, config: RelayConfig, *, clock: Callable[[], float] = time.monotonic):
        self.config = config
        self._clock = clock
        self.seed = config.seed if config.seed is not None else secrets.randbelow(1 << 32)
        self._thread: threading.Thread | None = None
        self._stopping = False
        self._error: BaseException | None = None
        self._socks: tuple | None = None
        self._t0 = 0.0
        self._t_stop: float | None = None
        self._companion: tuple[str, int] | None = None
        self._gate = DatagramGate(key=config.signing_key, move_quiet_s=config.move_quiet_s)
        self._io = {d: _IoCounts() for d in DIRECTIONS}
        self._pipes: dict[str, FaultPipeline] = {}
        self.listen_address: tuple[str, int] | None = None
        self.vehicle_side_address: tuple[str, int] | None = None

    # -- lifecycle ----------------------------------------------------------------------------
    def start(self) -> "Relay":
        if self._thread is not None:
            raise RuntimeError("relay already started")
        cfg = self.config
        to_addr = _resolve(*cfg.to, "to")
        listen_addr = _resolve(*cfg.listen, "listen")
        lsock = self._bind(listen_addr, "listen")
        try:
            side_host = "127.0.0.1" if ipaddress.ip_address(to_addr[0]).is_loopback else "0.0.0.0"
            vsock = self._bind((side_host, 0), "to")
        except BaseException:
            lsock.close()
            raise
        wake_r, wake_w = socket.socketpair()
        for s in (lsock, vsock, wake_r):
            s.setblocking(False)
        self._socks = (lsock, vsock, wake_r, wake_w)
        self._to_addr = to_addr
        self.listen_address = lsock.getsockname()
        self.vehicle_side_address = vsock.getsockname()
        self._t0 = self._clock()
        self._pipes = {d: FaultPipeline(getattr(cfg, d), random.Random(f"quadlink-relay/{self.seed}/{d}"),
                                        self._t0) for d in DIRECTIONS}
        self._thread = threading.Thread(target=self._run, name="quadlink-relay", daemon=True)
        self._thread.start()
        return self

    @staticmethod
    def _bind(addr: tuple[str, int], which: str) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            try:
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RECV_BUFFER_B)
            except OSError:
                pass                     # best effort: the kernel caps it at rmem_max anyway
            s.bind(addr)
        except OSError as e:
            s.close()
            where = f"{addr[0]}:{addr[1]}"
            if e.errno == errno.EADDRINUSE:
                msg = f"{where} is already in use; choose a free port, or stop whatever is bound to it"
            elif e.errno == errno.EADDRNOTAVAIL:
                msg = f"{where} is not an address of this machine; use 127.0.0.1 or one of its own addresses"
            elif e.errno == errno.EACCES:
                msg = f"{where}: permission denied; ports below 1024 need privileges, use a higher port"
            else:
                msg = f"{where}: cannot bind: {e.strerror}"
            raise RelayError(msg, which) from None
        return s

    def stop(self) -> RelayStats:
        """Stop the loop, close the sockets, return the final stats. Idempotent. Datagrams
        still queued are discarded (reported as `in_flight`)."""
        if self._thread is not None and self._t_stop is None:
            self._stopping = True
            try:
                self._socks[3].send(b"x")
            except OSError:
                pass
            self._thread.join(timeout=5.0)
            self._t_stop = self._clock()
            for s in self._socks:
                s.close()
        if self._error is not None:
            err, self._error = self._error, None
            raise RuntimeError(f"relay loop failed: {err!r}") from err
        return self.stats()

    def __enter__(self) -> "Relay":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def pop_notices(self) -> list[tuple[str, str]]:
        """(text, level) notices since the last call (the companion followed elsewhere)."""
        out, self._gate.notices[:] = list(self._gate.notices), []
        return out

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def error(self) -> BaseException | None:
        return self._error

    # -- status ---------------------------------------------------------------------------------
    def stats(self) -> RelayStats:
        end = self._t_stop if self._t_stop is not None else self._clock()
        per = {}
        for d in DIRECTIONS:
            io, pipe = self._io[d], self._pipes.get(d)
            per[d] = DirectionStats(
                received=io.received, forwarded=io.forwarded,
                dropped_loss=pipe.dropped_loss if pipe else 0,
                dropped_outage=pipe.dropped_outage if pipe else 0,
                duplicated=pipe.duplicated if pipe else 0,
                reordered=pipe.reordered if pipe else 0,
                delayed=pipe.delayed if pipe else 0,
                in_flight=pipe.in_flight if pipe else 0,
                send_errors=io.send_errors, unroutable=io.unroutable, ignored=io.ignored,
                release_late=Lateness.of(pipe.release_late_s if pipe else None),
                release_late_own=Lateness.of(pipe.own_late_s if pipe else None))
        return RelayStats(elapsed_s=(end - self._t0) if self._thread else 0.0, seed=self.seed,
                          listen=self.listen_address, companion=self._companion,
                          companion_moves=self._gate.moves,
                          to_vehicle=per[TO_VEHICLE], to_companion=per[TO_COMPANION])

    # -- the loop -------------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            self._loop()
        except BaseException as e:      # surfaced by stop() and `error`
            self._error = e

    def _loop(self) -> None:
        lsock, vsock, wake_r, _ = self._socks
        rlist = [lsock, vsock, wake_r]
        clock = self._clock
        to_addr = self._to_addr
        up, down = self._pipes[TO_VEHICLE], self._pipes[TO_COMPANION]
        up_io, down_io = self._io[TO_VEHICLE], self._io[TO_COMPANION]
        up_active, down_active = up.spec.active, down.spec.active
        recvfrom_l, recvfrom_v = lsock.recvfrom, vsock.recvfrom
        send_up, send_down = vsock.sendto, lsock.sendto
        select_ = select.select
        gate = self._gate
        gate_admit = gate.admit

        def to_vehicle(batch):
            for d in batch:
                try:
                    send_up(d, to_addr)
                    up_io.forwarded += 1
                except OSError:
                    up_io.send_errors += 1

        def to_companion(batch):
            addr = self._companion
            if addr is None:
                down_io.unroutable += len(batch)
                return
            for d in batch:
                try:
                    send_down(d, addr)
                    down_io.forwarded += 1
                except OSError:
                    down_io.send_errors += 1

        while not self._stopping:
            a, b = up.next_deadline(), down.next_deadline()
            deadline = a if b is None else (b if a is None else min(a, b))
            if deadline is None:
                timeout = wake = None
            else:
                t = clock()
                timeout = max(0.0, deadline - t)
                wake = (t + timeout, 0.0)          # when select should return; past due: our backlog
            readable = select_(rlist, (), (), timeout)[0]
            if wake is not None:
                wake = (wake[0], clock())          # an oversleep past it is the OS's, not the relay's
            if self._stopping:
                break
            if readable:
                now = clock()
                if lsock in readable:
                    for _ in range(_BATCH):
                        try:
                            data, addr = recvfrom_l(MAX_DATAGRAM_B)
                        except (BlockingIOError, InterruptedError):
                            break
                        except OSError:          # e.g. ICMP-reported errors on some systems
                            break
                        if not gate_admit(data, addr, now):
                            up_io.ignored += 1
                            continue
                        self._companion = gate.source
                        up_io.received += 1
                        if up_active:
                            out = up.push(data, now)
                            if out:
                                to_vehicle(out)
                        else:
                            try:
                                send_up(data, to_addr)
                                up_io.forwarded += 1
                            except OSError:
                                up_io.send_errors += 1
                if vsock in readable:
                    for _ in range(_BATCH):
                        try:
                            data, addr = recvfrom_v(MAX_DATAGRAM_B)
                        except (BlockingIOError, InterruptedError):
                            break
                        except OSError:
                            break
                        if addr != to_addr:
                            down_io.ignored += 1
                            continue
                        down_io.received += 1
                        if down_active:
                            out = down.push(data, now)
                            if out:
                                to_companion(out)
                        else:
                            to_companion((data,))
                if wake_r in readable:
                    try:
                        wake_r.recv(64)
                    except OSError:
                        pass
            if up_active or down_active:
                now = clock()
                if up_active:
                    due = up.pop_due(now, wake)
                    if due:
                        to_vehicle(due)
                if down_active:
                    due = down.pop_due(now, wake)
                    if due:
                        to_companion(due)
