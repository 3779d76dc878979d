"""Fault-injecting UDP relay between a companion and a vehicle.

    companion --> [listen socket] relay [vehicle-side socket] --> vehicle (`to`)
    companion <-- [listen socket]       [vehicle-side socket] <-- vehicle

Whoever sends to the listen socket is the companion; its datagrams go to the vehicle from
a second socket on an OS-chosen port, so a vehicle that "replies to whoever last spoke"
(PX4 SITL, the bundled vehicle) answers the relay. The vehicle's datagrams go back to the
companion's most recent address. Datagrams arriving at the vehicle-side socket from anyone
but the vehicle are ignored (counted), and nothing is ever sent anywhere but those two
addresses. (Anyone who can reach the listen port becomes "the companion" by sending one
datagram, as with PX4's reply-to-last-sender links: this is a test tool, bind it to
127.0.0.1.) The relay forwards bytes: it neither parses nor signs MAVLink, so it is
transparent to MAVLink 2 signing (a replayed or duplicated signed frame is the receiver's
problem, which is the point of testing through it).

Faults are set per direction (`FaultSpec`) and drawn from a seeded RNG per direction:

- loss: each datagram is dropped with probability `loss`;
- delay: each datagram is held for `delay_ms` +- uniform `jitter_ms` (clipped at 0) and
  released by deadline from a heap; `select.select` timeouts give sub-millisecond release
  (selectors/epoll round up to whole milliseconds, see shared/PERF_NOTES.md). With jitter,
  a later datagram can overtake an earlier one, as on a real jittery path;
- duplicate: the datagram is sent twice, back to back;
- reorder: the datagram is held until the next one of its direction arrives, which is sent
  first; if none arrives within `reorder_hold_ms` it goes out alone, in order (a lone command
  must not be held forever, and a lockstep peer would stall);
- outages: datagrams *arriving* during any window [t0, t1) seconds after `start()` are
  dropped (datagrams already queued when a window opens still go out).

Every datagram consumes the same four random draws whatever happens to it, so the fault
applied to the k-th datagram of a direction depends only on the seed and k (outages and the
reorder hold timeout depend on time too, by nature).

`FaultPipeline` is the sans-I/O part (datagrams and `now` in, datagrams out) and is what the
tests drive with a fake clock; `Relay` is the thin socket layer, one thread, one
`select.select` loop.
"""
from __future__ import annotations

import dataclasses
import errno
import heapq
import ipaddress
import math
import random
import secrets
import select
import socket
import threading
import time
from typing import Callable

from quadlink.base.config import ConfigError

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

def _check_probability(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (0.0 <= value <= 1.0):
        raise ConfigError(f"{name} must be a probability in [0, 1], not {value!r} (e.g. 0.05 for 5 %)")
    return float(value)


def _check_duration_ms(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or value < 0:
        raise ConfigError(f"{name} must be a finite number of milliseconds >= 0, not {value!r}")
    return float(value)


def _check_outage(name: str, window) -> tuple[float, float]:
    try:
        t0, t1 = (float(x) for x in window)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a pair (t0_s, t1_s), not {window!r}") from None
    if not (math.isfinite(t0) and math.isfinite(t1)) or t0 < 0:
        raise ConfigError(f"{name} {t0:g}:{t1:g}: times must be finite seconds >= 0 since the "
                          "relay started")
    if t0 >= t1:
        raise ConfigError(f"{name} {t0:g}:{t1:g}: the window must end after it starts "
                          f"(T0 < T1), e.g. {t0:g}:{t0 + 1:g}")
    return (t0, t1)


@dataclasses.dataclass(frozen=True)
class FaultSpec:
    """The faults applied to one direction. All zero: a transparent relay."""
    loss: float = 0.0                 # probability a datagram is dropped
    delay_ms: float = 0.0             # base one-way delay added [ms]
    jitter_ms: float = 0.0            # delay is uniform in delay_ms +- jitter_ms, clipped at 0 [ms]
    duplicate: float = 0.0            # probability a datagram is sent twice
    reorder: float = 0.0              # probability a datagram swaps places with the next one
    reorder_hold_ms: float = 50.0     # longest a datagram waits for a swap partner [ms]
    outages_s: tuple[tuple[float, float], ...] = ()   # [t0, t1) since start, everything dropped

    def __post_init__(self):
        for name in ("loss", "duplicate", "reorder"):
            object.__setattr__(self, name, _check_probability(name, getattr(self, name)))
        for name in ("delay_ms", "jitter_ms", "reorder_hold_ms"):
            object.__setattr__(self, name, _check_duration_ms(name, getattr(self, name)))
        outages = tuple(_check_outage("outage", w) for w in self.outages_s)
        object.__setattr__(self, "outages_s", tuple(sorted(outages)))

    @property
    def active(self) -> bool:
        return bool(self.loss or self.delay_ms or self.jitter_ms or self.duplicate
                    or self.reorder or self.outages_s)


NO_FAULTS = FaultSpec()


@dataclasses.dataclass(frozen=True)
class RelayConfig:
    listen: tuple[str, int]           # where the companion sends; port 0: OS-chosen
    to: tuple[str, int]               # the vehicle
    to_vehicle: FaultSpec = NO_FAULTS
    to_companion: FaultSpec = NO_FAULTS
    seed: int | None = None           # None: a random seed, reported in the stats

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

    @classmethod
    def symmetric(cls, listen, to, faults: FaultSpec = NO_FAULTS, *, directions=DIRECTIONS,
                  seed: int | None = None) -> "RelayConfig":
        """The same faults on each direction in `directions`, none on the other."""
        unknown = set(directions) - set(DIRECTIONS)
        if unknown:
            raise ConfigError(f"unknown direction {sorted(unknown)[0]!r}; valid: {', '.join(DIRECTIONS)}")
        return cls(listen=listen, to=to, seed=seed,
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


def parse_outage(text: str, name: str = "outage") -> tuple[float, float]:
    """'T0:T1' seconds since start -> (t0_s, t1_s)."""
    parts = text.split(":") if isinstance(text, str) else []
    if len(parts) != 2:
        raise ConfigError(f"{name} {text!r} is not T0:T1 (seconds since the relay started), e.g. 5:7.5")
    try:
        window = (float(parts[0]), float(parts[1]))
    except ValueError:
        raise ConfigError(f"{name} {text!r}: T0 and T1 must be numbers of seconds, e.g. 5:7.5") from None
    return _check_outage(name, window)


# ---------------------------------------------------------------------------------------------
# statistics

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
    ignored: int = 0         # datagrams at the vehicle-side socket not from the vehicle

    @property
    def dropped(self) -> int:
        return self.dropped_loss + self.dropped_outage


@dataclasses.dataclass(frozen=True)
class RelayStats:
    elapsed_s: float
    seed: int
    listen: tuple[str, int] | None
    companion: tuple[str, int] | None       # last address that spoke to the listen socket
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
                ("ignored (not vehicle)", "ignored")]
        lines = [f"relay stats after {self.elapsed_s:.1f} s (seed {self.seed})",
                 f"  {'':22}{'to vehicle':>12}{'to companion':>14}"]
        for label, field in rows:
            lines.append(f"  {label:22}{getattr(self.to_vehicle, field):>12}"
                         f"{getattr(self.to_companion, field):>14}")
        return "\n".join(lines)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


# ---------------------------------------------------------------------------------------------
# one direction's faults, sans-I/O

class FaultPipeline:
    """Applies a `FaultSpec` to the datagrams of one direction.

    `push(datagram, now)` returns the datagrams to send immediately; `pop_due(now)` returns
    those whose deadline has come; `next_deadline()` says when to call it next. `now` is in
    seconds on any monotonic clock, `t0` on the same clock (outage windows count from it).
    """

    def __init__(self, spec: FaultSpec, rng: random.Random, t0: float):
        self.spec = spec
        self._rng = rng
        self._t0 = t0
        self._delay_s = spec.delay_ms / 1000.0
        self._jitter_s = spec.jitter_ms / 1000.0
        self._hold_s = spec.reorder_hold_ms / 1000.0
        self._heap: list[tuple[float, int, bytes]] = []
        self._seq = 0
        self._held: tuple[bytes, bool, float, float] | None = None   # data, dup, delay_s, until
        self.received = 0
        self.dropped_loss = 0
        self.dropped_outage = 0
        self.duplicated = 0
        self.reordered = 0
        self.delayed = 0

    @property
    def in_flight(self) -> int:
        return len(self._heap) + (self._held is not None)

    def next_deadline(self) -> float | None:
        heap, held = self._heap, self._held
        if held is None:
            return heap[0][0] if heap else None
        return min(heap[0][0], held[3]) if heap else held[3]

    def push(self, data: bytes, now: float) -> list[bytes]:
        self.received += 1
        spec = self.spec
        r = self._rng.random
        u_loss, u_dup, u_reorder, u_delay = r(), r(), r(), r()   # always four: reproducible
        if spec.outages_s:
            elapsed = now - self._t0
            for t0, t1 in spec.outages_s:
                if t0 <= elapsed < t1:
                    self.dropped_outage += 1
                    return []
        if u_loss < spec.loss:
            self.dropped_loss += 1
            return []
        delay_s = self._delay_s
        if self._jitter_s:
            delay_s = max(0.0, delay_s + (2.0 * u_delay - 1.0) * self._jitter_s)
        dup = u_dup < spec.duplicate
        out: list[bytes] = []
        held = self._held
        if held is not None:
            self._held = None
            self.reordered += 1
            self._release(data, dup, delay_s, now, out)
            self._release(held[0], held[1], held[2], now, out)
        elif u_reorder < spec.reorder:
            self._held = (data, dup, delay_s, now + self._hold_s)
        else:
            self._release(data, dup, delay_s, now, out)
        return out

    def pop_due(self, now: float) -> list[bytes]:
        out: list[bytes] = []
        held = self._held
        if held is not None and held[3] <= now:          # no partner came: send it in order
            self._held = None
            self._release(held[0], held[1], held[2], now, out)
        heap = self._heap
        while heap and heap[0][0] <= now:
            out.append(heapq.heappop(heap)[2])
        return out

    def _release(self, data: bytes, dup: bool, delay_s: float, now: float, out: list) -> None:
        if dup:
            self.duplicated += 1
        if delay_s <= 0.0:
            out.append(data)
            if dup:
                out.append(data)
            return
        self.delayed += 1
        deadline = now + delay_s
        for _ in range(2 if dup else 1):
            self._seq += 1
            heapq.heappush(self._heap, (deadline, self._seq, data))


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
                send_errors=io.send_errors, unroutable=io.unroutable, ignored=io.ignored)
        return RelayStats(elapsed_s=(end - self._t0) if self._thread else 0.0, seed=self.seed,
                          listen=self.listen_address, companion=self._companion,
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
            timeout = None if deadline is None else max(0.0, deadline - clock())
            readable = select_(rlist, (), (), timeout)[0]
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
                        self._companion = addr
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
                    due = up.pop_due(now)
                    if due:
                        to_vehicle(due)
                if down_active:
                    due = down.pop_due(now)
                    if due:
                        to_companion(due)
