"""The faults a relay applies to one direction of a link, sans-I/O (datagrams and `now` in).

Faults are set per direction (`FaultSpec`) and drawn from a seeded RNG per direction:

- loss: each datagram is dropped with probability `loss`;
- delay: each datagram is held for `delay_ms` +- uniform `jitter_ms` (clipped at 0) and
  released by deadline from a heap; `select.select` timeouts give sub-millisecond release
  (selectors/epoll round up to whole milliseconds, see docs/performance.md). With jitter,
  a later datagram can overtake an earlier one, as on a real jittery path;
- duplicate: the datagram is sent twice, back to back;
- reorder: the datagram is held until the next one of its direction arrives, which is sent
  first; if none arrives within `reorder_hold_ms` it goes out alone, in order (a lone command
  must not be held forever, and a lockstep peer would stall);
- outages: datagrams *arriving* during any window [t0, t1) seconds after `start()` are
  dropped (datagrams already queued when a window opens still go out).

Each delayed datagram's release lateness (the `now` of the `pop_due` that releases it minus
its deadline) goes into `release_late_s`, a bounded `Distribution`; the relay calls `pop_due`
with a fresh clock reading and sends what it returns at once. On a loaded machine most of it
is the OS running the relay's thread late after its timed wait; given that wait (`wake=(asked,
woke)`), the part after `max(asked, deadline)` that the OS overslept is taken off and the rest,
the relay's own share (a wait asked too long, a backlog, slow work), goes into `own_late_s`.

Every datagram consumes the same four random draws whatever happens to it, so the fault
applied to the k-th datagram of a direction depends only on the seed and k (outages and the
reorder hold timeout depend on time too, by nature).
"""
from __future__ import annotations

import dataclasses
import heapq
import math
import random

from quadlink.base.config import ConfigError
from quadlink.base.stats import Distribution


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
        self.release_late_s = Distribution()   # now - deadline at release [s]
        self.own_late_s = Distribution()       # the same less the OS's oversleep [s]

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

    def pop_due(self, now: float, wake: tuple[float, float] | None = None) -> list[bytes]:
        """`wake`: (asked, woke), when the caller's timed wait was due to end and when it did."""
        out: list[bytes] = []
        held = self._held
        if held is not None and held[3] <= now:          # no partner came: send it in order
            self._held = None
            self._release(held[0], held[1], held[2], now, out)
        heap = self._heap
        if heap and heap[0][0] <= now:
            late, own = self.release_late_s.add, self.own_late_s.add
            asked, woke = wake if wake is not None else (now, now)
            while heap and heap[0][0] <= now:
                deadline, _, data = heapq.heappop(heap)
                late(now - deadline)
                own(now - deadline - max(0.0, woke - max(asked, deadline)))
                out.append(data)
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
