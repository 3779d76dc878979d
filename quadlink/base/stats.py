"""Bounded-memory statistics for loops that run as long as the battery lasts.

A companion at 250 Hz ticks 900 000 times an hour: keeping every lateness value, tick time or
prediction horizon (8 bytes each in an array) grows the process by ~20 MB an hour. These keep
a fixed amount of state whatever the flight length:

- `Distribution`: counts in log-spaced bins (2 % wide) between 0.1 us and 100 s plus the exact
  count, minimum, maximum and mean, so a quantile is known to within 2 % (relative) and the
  extremes exactly. 1 050 counters, 8 kB.
- `Intervals`: the rate and the jitter (population standard deviation of the intervals) of a
  sequence of timestamps, by Welford's running update.
- `SlidingMin`: the minimum of (time, value) samples over a time window in O(1) amortized
  (the monotonic-deque algorithm), for minima that are read every tick.
"""
from __future__ import annotations

import math
from array import array
from collections import deque


class Distribution:
    """Non-negative durations [s] (negative ones count as 0): quantiles to 2 %."""

    LO_S = 1e-7
    HI_S = 1e2
    RATIO = 1.02
    _SCALE = 1.0 / math.log(RATIO)
    N_BINS = int(math.ceil(math.log(HI_S / LO_S) * _SCALE)) + 1  # bin 0: [0, LO_S)

    __slots__ = ("counts", "n", "min", "max", "total")

    def __init__(self):
        self.counts = array("q", bytes(8 * (self.N_BINS + 1)))  # last bin: >= 100 s
        self.n = 0
        self.min = math.inf
        self.max = -math.inf
        self.total = 0.0

    def add(self, v: float) -> None:
        if not v == v:  # NaN: nothing to count
            return
        self.n += 1
        self.total += v
        if v < self.min:
            self.min = v
        if v > self.max:
            self.max = v
        if v < self.LO_S:
            i = 0
        elif v >= self.HI_S:  # also infinity, which has no log bin
            i = self.N_BINS
        else:
            i = min(self.N_BINS, 1 + int(math.log(v / self.LO_S) * self._SCALE))
        self.counts[i] += 1

    def __len__(self) -> int:
        return self.n

    def quantile(self, q: float) -> float | None:
        """The value of rank min(n - 1, int(q n)) in sorted order (the rank the loops have
        always reported), as the geometric middle of its bin, clamped to [min, max]."""
        if self.n == 0:
            return None
        rank = min(self.n - 1, int(q * self.n))
        if rank == 0:
            return self.min
        if rank == self.n - 1:
            return self.max
        seen = 0
        for i, c in enumerate(self.counts):
            seen += c
            if seen > rank:
                break
        if i == 0:
            mid = 0.5 * self.LO_S
        else:
            mid = self.LO_S * self.RATIO ** (i - 0.5)
        return min(self.max, max(self.min, mid))

    @property
    def mean(self) -> float | None:
        return self.total / self.n if self.n else None


class Intervals:
    """Rate and jitter of timestamps, in constant memory."""

    __slots__ = ("n", "first", "last", "_mean", "_m2")

    def __init__(self):
        self.n = 0
        self.first = self.last = None
        self._mean = 0.0
        self._m2 = 0.0

    def add(self, t: float) -> None:
        if self.n:
            d = t - self.last
            k = self.n  # intervals so far, this one included
            delta = d - self._mean
            self._mean += delta / k
            self._m2 += delta * (d - self._mean)
        else:
            self.first = t
        self.last = t
        self.n += 1

    @property
    def rate_hz(self) -> float | None:
        if self.n < 2 or self.last <= self.first:
            return None
        return (self.n - 1) / (self.last - self.first)

    @property
    def jitter_s(self) -> float | None:
        """Population standard deviation of the intervals [s]."""
        if self.n < 2:
            return None
        return math.sqrt(max(0.0, self._m2 / (self.n - 1)))


class SlidingMin:
    """min(value) over the samples of the last `window_s` (times must not go backwards)."""

    __slots__ = ("window_s", "_q")

    def __init__(self, window_s: float):
        self.window_s = window_s
        self._q: deque = deque()  # (time, value), values increasing front to back

    def add(self, t: float, v: float) -> None:
        q = self._q
        while q and q[-1][1] >= v:
            q.pop()  # never the minimum again: v is newer and no larger
        q.append((t, v))
        self.expire(t)

    def expire(self, now: float) -> None:
        q = self._q
        while q and q[0][0] < now - self.window_s:
            q.popleft()

    def clear(self) -> None:
        self._q.clear()

    @property
    def value(self) -> float | None:
        return self._q[0][1] if self._q else None

    def __len__(self) -> int:
        return len(self._q)
