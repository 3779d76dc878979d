"""Real-time timing: drift-free deadlines, the sleep-then-spin wait, and the loop's statistics.

Ticks sit on absolute deadlines t0 + k T (sleep to shortly before, then spin: SpinTuner,
docs/performance.md); a late tick does not shift later ones, and missed deadlines are skipped, not
bunched. Everything here takes the time from its caller, so it is tested on a fake clock.
"""
from __future__ import annotations

import math
import sys
from collections import deque
from contextlib import contextmanager

from quadlink.base.stats import Distribution, Intervals


class LoopTiming:
    """A loop's timing in constant memory (quadlink.base.stats): tick rate and jitter, lateness
    distribution, and the last RECENT lateness values for the live status line."""

    RECENT = 256

    def __init__(self):
        self.intervals = Intervals()
        self.late = Distribution()
        self.recent = deque(maxlen=self.RECENT)

    def add(self, now: float, late: float) -> None:
        self.intervals.add(now)
        self.late.add(late)
        self.recent.append(late)

    def __len__(self) -> int:
        return self.intervals.n

    def stats(self, period_s: float, misses: int) -> dict:
        n, iv, la = self.intervals.n, self.intervals, self.late
        jitter = iv.jitter_s
        out = {"ticks": n, "period_ms": 1e3 * period_s, "deadline_misses": misses,
               "achieved_hz": iv.rate_hz, "lateness_p50_ms": None, "lateness_p99_ms": None,
               "lateness_max_ms": None, "jitter_ms": None if jitter is None else 1e3 * jitter}
        if n:
            out["lateness_p50_ms"] = 1e3 * la.quantile(0.5)
            out["lateness_p99_ms"] = 1e3 * la.quantile(0.99)
            out["lateness_max_ms"] = 1e3 * la.max
        return out


class Scheduler:
    """Absolute deadlines t0 + k T (drift-free). Pure: the caller passes the time.

    `deadline` is the next tick's due time. `tick(now)` records a tick that ran at `now` and
    moves on to the first deadline still in the future, counting the ones skipped as misses,
    so a stall is followed by one tick, not a burst."""

    def __init__(self, period_s: float, t0_s: float):
        if not (period_s > 0.0 and math.isfinite(period_s)):
            raise ValueError(f"scheduler period must be positive, not {period_s!r}")
        self.period = period_s
        self.t0 = t0_s
        self.k = 0
        self.ticks = 0
        self.misses = 0
        self.timing = LoopTiming()

    @property
    def deadline(self) -> float:
        return self.t0 + self.k * self.period

    def tick(self, now: float) -> float:
        late = now - self.deadline
        self.timing.add(now, late)
        self.ticks += 1
        k_next = self.k + 1
        # The first deadline strictly after now; every one jumped over was missed.
        behind = int(math.floor((now - self.t0) / self.period)) + 1
        if behind > k_next:
            self.misses += behind - k_next
            k_next = behind
        self.k = k_next
        return late

    def stats(self) -> dict:
        return self.timing.stats(self.period, self.misses)


class SpinTuner:
    """How long before a deadline to stop sleeping and spin: the wake-up overshoot of this
    machine's timed waits, learnt from the loop's own waits. Spinning costs CPU for every
    microsecond of it (a fixed 0.3 ms was 7.5 % of a core at 250 Hz); too short a spin makes
    ticks late by the overshoot (~70 us here with Linux's default 50 us timer slack, ~10-50 us
    with 1 us). spin_s = the 99th percentile of the last WINDOW overshoots + MARGIN_S, within
    [MIN_S, MAX_S]; INITIAL_S until WINDOW // 4 waits have been seen."""

    INITIAL_S = 3e-4
    MIN_S = 2e-5
    MAX_S = 1e-3
    MARGIN_S = 2e-5
    WINDOW = 256

    def __init__(self):
        self.spin_s = self.INITIAL_S
        self._over = deque(maxlen=self.WINDOW)
        self._since = 0

    def add(self, overshoot_s: float) -> None:
        self._over.append(overshoot_s)
        self._since += 1
        if self._since >= 32 and len(self._over) >= self.WINDOW // 4:
            self._since = 0
            s = sorted(self._over)
            spin = s[int(0.99 * (len(s) - 1))] + self.MARGIN_S
            self.spin_s = min(self.MAX_S, max(self.MIN_S, spin))


@contextmanager
def fine_timer_slack(slack_ns: int = 1000):
    """Linux lets a timed wait end up to the thread's timer slack (default 50 us) late, to
    batch wake-ups; a real-time loop wants its wake-ups on time (measured: select's overshoot
    p50 ~70 us -> ~10-50 us with 1 us), so the loop's thread asks for `slack_ns` and gives the
    old value back after. Elsewhere (no prctl) it does nothing."""
    prctl = _prctl()
    old = None
    if prctl is not None:
        old = prctl(30, 0, 0, 0, 0)  # PR_GET_TIMERSLACK
        if old < 0 or prctl(29, slack_ns, 0, 0, 0) != 0:  # PR_SET_TIMERSLACK
            old = None
    try:
        yield
    finally:
        if old is not None:
            prctl(29, old, 0, 0, 0)


def _prctl():
    if not sys.platform.startswith("linux"):
        return None
    try:
        import ctypes
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


def wait_until(deadline: float, clock, wait, on_wake=None, spin_s: float = 3e-4, tuner: SpinTuner | None = None) -> None:
    """Block until `deadline` on `clock`: `wait(timeout)` (a select on the link, which returns
    early, true, when data arrives; `on_wake()` then handles it) until `spin_s` (or the
    tuner's figure) before the deadline, then spin, still handling arrivals (docs/performance.md:
    sleep-then-spin halves p99 lateness). A wait that timed out tells the tuner how late it
    woke."""
    while True:
        now = clock()
        rem = deadline - now
        if rem <= 0.0:
            return
        spin = tuner.spin_s if tuner is not None else spin_s
        if rem > spin:
            woke = wait(rem - spin)
            if tuner is not None and not woke:
                tuner.add(clock() - (deadline - spin))
        if on_wake is not None:
            on_wake()
