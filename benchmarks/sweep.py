"""Sweep throughput: flights per second and aggregate x real time of `quadlink sweep` on every
usable core, beside N x one flight's rate measured in the same run (so the ratio is the
parallel efficiency, pool start-up and Parquet writes included).

Goal (with the compiled engine): 10 000 flights of 30 s at 1 kHz in <= 3 minutes on a 2-core
machine, i.e. an aggregate >= 10 000 x 30 / 180 = 1667 x real time.
"""
from __future__ import annotations

import os
import statistics
import tempfile
import time
from pathlib import Path

from .core import Row

GOAL_FLIGHTS, GOAL_FLIGHT_S, GOAL_WALL_S = 10_000, 30.0, 180.0
GOAL_X_RT = GOAL_FLIGHTS * GOAL_FLIGHT_S / GOAL_WALL_S

SPEC = """\
[sweep]
name = "bench"
base_scenario = "disturbed_unknown_drag"
controllers = ["absmc-ext"]
flights = {flights}
seed = 1
duration_s = {duration}
steady_from_s = {steady}

[vary]
mass_scale = {{ dist = "uniform", low = 0.8, high = 1.2 }}
drag_pos_scale = {{ dist = "loguniform", low = 1.0, high = 500.0 }}
disturbance_amp_scale = {{ dist = "uniform", low = 0.0, high = 2.0 }}
"""


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def sweep_rows(quick: bool) -> list[Row]:
    from quadlink.sweep.engine import ENGINE
    from quadlink.sweep.runner import fly_one, run_sweep
    from quadlink.sweep.spec import load_spec
    flights = 8 if quick else 40
    duration = 5.0 if quick else 30.0
    workers = _cores()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.toml"
        path.write_text(SPEC.format(flights=flights, duration=duration, steady=duration / 3))
        spec = load_spec(path)
        # a one-flight sweep first: imports (pyarrow, and the pandas it loads: ~1.5 s) and the
        # base scenario out of the timing
        run_sweep(load_spec(path, flights=1), Path(tmp) / "warm", workers=1)
        singles = []
        for i in range(1 if quick else 3):
            t0 = time.perf_counter()
            fly_one(spec, i, "absmc-ext")
            singles.append(time.perf_counter() - t0)
        one_s = statistics.median(singles)
        # one worker, in process: what the runner adds to the flights (sampling, rows, Parquet
        # parts, fsync), with a sweep's fixed costs (spec hash, output directory) spread over few
        inline_n = 2 if quick else 4
        t0 = time.perf_counter()
        run_sweep(load_spec(path, flights=inline_n), Path(tmp) / "inline", workers=1)
        inline_s = (time.perf_counter() - t0) / inline_n
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
        t0 = time.perf_counter()
        outcome = run_sweep(spec, Path(tmp) / "out", workers=workers)
        wall = time.perf_counter() - t0
    if outcome.flown != flights:
        raise RuntimeError(f"sweep benchmark flew {outcome.flown} of {flights} flights")
    rate = flights / wall
    x_rt = flights * duration / wall
    extra = {"engine": ENGINE, "workers": workers, "flights": flights, "flight_s": duration,
             "wall_s": wall, "single_flight_wall_s": one_s,
             "projected_goal_wall_s": GOAL_FLIGHTS * GOAL_FLIGHT_S / x_rt,
             "load_avg_1min_before": load}
    label = f"{flights} x {duration:.0f} s flights, {workers} workers, {ENGINE} engine"
    return [
        Row(f"sweep on 1 worker, in process ({duration:.0f} s flights)", "s/flight", inline_s, 0.0,
            "one flight by fly_one", one_s, "", None, {"flights": inline_n}),
        Row(f"sweep throughput ({label})", "flights/s", rate, 0.0,
            f"{workers} x one flight in process", workers / one_s, "", None, extra),
        Row(f"sweep aggregate speed ({label})", "x RT", x_rt, 0.0,
            f"{workers} x one flight's x RT", workers * duration / one_s,
            f">= {GOAL_X_RT:.0f} x RT (10 000 x 30 s in 3 min)", x_rt >= GOAL_X_RT, extra),
    ]


SECTIONS = (sweep_rows,)
