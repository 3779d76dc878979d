"""The sweep's progress line on stderr: flights done, rate, ETA and the running success rate
per controller. On a terminal it is one line rewritten in place; into a file or a pipe it is a
plain line every REPORT_EVERY_S, so a log stays readable."""
from __future__ import annotations

import math
import sys
import time

REPORT_EVERY_S = 10.0
REDRAW_EVERY_S = 0.2


def _duration(s: float) -> str:
    if not math.isfinite(s):
        return "--"
    s = int(round(s))
    h, rest = divmod(s, 3600)
    m, sec = divmod(rest, 60)
    return f"{h}h{m:02d}m" if h else f"{m}m{sec:02d}s" if m else f"{sec}s"


class Progress:
    def __init__(self, total: int, controllers, threshold_m: float, *, done: int = 0,
                 stream=None, clock=time.monotonic, label: str = "sweep"):
        self.total, self.done0, self.done = total, done, done
        self.controllers = tuple(controllers)
        self.threshold_m = threshold_m
        self.ok = {c: 0 for c in self.controllers}
        self.n = {c: 0 for c in self.controllers}
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.clock = clock
        self.t0 = clock()
        self.last = -math.inf
        self.label = label
        self.width = 0

    def count(self, rows) -> None:
        """Count rows without drawing (the rows a resumed sweep already had)."""
        for r in rows:
            c = r["controller"]
            if c in self.n:
                self.n[c] += 1
                rms = r["steady_rms_error_m"]
                self.ok[c] += bool(not r["diverged"] and rms == rms and rms <= self.threshold_m)

    def __call__(self, rows) -> None:
        self.count(rows)
        self.done += len({r["flight_id"] for r in rows})
        now = self.clock()
        if now - self.last >= (REDRAW_EVERY_S if self.tty else REPORT_EVERY_S) or self.done >= self.total:
            self.last = now
            self.draw(now)

    def line(self, now: float) -> str:
        el = now - self.t0
        new = self.done - self.done0
        rate = new / el if el > 0 else 0.0
        eta = (self.total - self.done) / rate if rate > 0 else math.inf
        pct = 100.0 * self.done / self.total if self.total else 100.0
        ok = " ".join(f"{c} {100.0 * self.ok[c] / self.n[c]:.0f}%" if self.n[c] else f"{c} -"
                      for c in self.controllers)
        return (f"{self.label}: {self.done}/{self.total} flights ({pct:.0f}%), {rate:.2f}/s, "
                f"ETA {_duration(eta)} | success (< {1000 * self.threshold_m:g} mm): {ok}")

    def draw(self, now: float | None = None) -> None:
        text = self.line(self.clock() if now is None else now)
        if self.tty:
            pad = max(0, self.width - len(text))
            self.width = len(text)
            self.stream.write("\r" + text + " " * pad)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty and self.width:
            self.stream.write("\n")
            self.stream.flush()
