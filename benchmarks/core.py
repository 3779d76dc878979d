"""Timing helpers and the row record every benchmark reports."""
from __future__ import annotations

import statistics
import time
from dataclasses import asdict, dataclass


@dataclass
class Row:
    figure: str
    unit: str
    median: float
    spread: float  # (max - min) / 2 over repeats, same unit
    reference: str = ""
    reference_median: float | None = None
    goal: str = ""
    met: bool | None = None
    extra: dict | None = None

    @property
    def ratio(self) -> float | None:
        if self.reference_median in (None, 0.0):
            return None
        return self.median / self.reference_median

    def to_json(self) -> dict:
        d = asdict(self)
        d["ratio"] = self.ratio
        return d


def per_call_us(fn, n: int, repeats: int = 5) -> tuple[float, float]:
    """Median and half-range of the per-call cost of fn() in microseconds."""
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        samples.append((time.perf_counter() - t0) / n * 1e6)
    return statistics.median(samples), (max(samples) - min(samples)) / 2


def repeat_s(fn, repeats: int) -> tuple[float, float, list]:
    """Median and half-range of wall seconds of fn() over repeats; the results too."""
    samples, results = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        results.append(fn())
        samples.append(time.perf_counter() - t0)
    return statistics.median(samples), (max(samples) - min(samples)) / 2, results


def fmt(v: float | None, digits: int = 3) -> str:
    if v is None:
        return "-"
    if abs(v) >= 100:
        return f"{v:.0f}"
    return f"{v:.{digits}g}"


def table(rows: list[Row]) -> str:
    head = f"{'figure':<58} {'median':>9} {'±':>7} {'unit':<8} {'reference':<34} {'ref':>9} {'ratio':>7}  goal"
    lines = [head, "-" * len(head)]
    for r in rows:
        mark = "" if r.met is None else ("  ok" if r.met else "  MISSED")
        lines.append(f"{r.figure:<58} {fmt(r.median):>9} {fmt(r.spread, 2):>7} {r.unit:<8} "
                     f"{r.reference:<34} {fmt(r.reference_median):>9} {fmt(r.ratio):>7}  {r.goal}{mark}")
    return "\n".join(lines)
