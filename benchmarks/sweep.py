"""Sweep figures (issue 25's goals), each beside the batch engine's own rate measured in the
same run: the core-seconds a flight costs when a task's flights are flown as one batch in
this process (`fly_task`), the engine's limit for a sweep's mix of flights.

Sections, each runnable alone (`python -m benchmarks --only SECTION`):
    sweep_share_rows   a batched flight's CPU with its vehicle's clock inputs shared by its
                       laws, against the same flights each computing its own (in process)
    sweep_rows         the bundled study through the CLI: 10 000 flights (1250 vehicles x its
                       8 laws) and a tenth of that on the local pool, the tenth on one worker
    sweep_dask_rows    200 vehicles on a real 2-worker Dask LocalCluster against the local pool
    sweep_memory_rows  peak RSS of every process of a 100 000-flight sweep (1 s flights)
    sweep_pool_rows    small sweeps with the local pool's workers forked from its fork server
                       (as the sweep does) against forked from the driver (as it did before)
A flight is one law on one sampled vehicle: `--flights N` flies N vehicles x the spec's laws.
Wall times on a shared machine are inflated by other work; the CPU rows are what to compare,
and every row records the load average.
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from .core import Row

GOAL_10K_S = 60.0


def _laws() -> int:
    from quadlink.sweep.spec import load_spec
    return len(load_spec("robustness").controllers)


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def _load() -> float:
    return os.getloadavg()[0]


def engine_core_s(vehicles: int = 40) -> float:
    """Core-seconds a flight of the bundled study costs flown as one batch in this process
    (the engine's own figure; the first call loads the engine and is not counted)."""
    from quadlink.sweep import flights
    from quadlink.sweep.spec import load_spec
    spec = load_spec("robustness", flights=vehicles + 1)
    flights.fly_task(spec, (vehicles,))
    c0 = time.process_time()
    rows = flights.fly_task(spec, tuple(range(vehicles)))
    return (time.process_time() - c0) / len(rows)


def sweep_share_rows(quick: bool) -> list[Row]:
    """The same task's flights (vehicles x the spec's laws) batched as a sweep flies them, each
    vehicle's clock-only inputs computed once for its laws (engine.exogenous), against the
    same flights with every flight its own vehicle (computed per flight, as before), in turns
    in this process: CPU a flight, and whether the results are the same."""
    import statistics
    from quadlink.base.gains import build_controller
    from quadlink.offline import batch
    from quadlink.sweep import flights
    from quadlink.sweep.sampling import controller_for, make_flight
    from quadlink.sweep.spec import load_spec
    n = 3 if quick else 12
    spec = load_spec("robustness", flights=n)
    base = flights._base(spec)
    veh, ctrls = [], []
    for i in range(n):
        fl = make_flight(spec, base, i)
        row = [controller_for(fl, c, entry=False) or build_controller(c, fl.scenario.model, entry=False)
               for c in spec.controllers]
        veh.append(batch.vehicle_flight(fl.scenario, row[0], fl.x0))
        ctrls.append(row)
    alone_v = [v for v, row in zip(veh, ctrls) for _ in row]
    alone_c = [[c] for row in ctrls for c in row]
    nf = len(alone_c)
    batch.fly_batch(veh[:1], [ctrls[0][:2]])  # (loads the batch engine)
    shared_s, alone_s = [], []
    for _ in range(2 if quick else 5):
        c0 = time.process_time()
        got = batch.fly_batch(veh, ctrls)
        shared_s.append((time.process_time() - c0) / nf)
        c0 = time.process_time()
        want = batch.fly_batch(alone_v, alone_c)
        alone_s.append((time.process_time() - c0) / nf)
    same = [repr(m) for r in got for m in r] == [repr(r[0]) for r in want]
    return [Row(f"sweep flight, clock inputs shared by the {len(spec.controllers)} laws of its vehicle",
                "ms CPU", 1e3 * statistics.median(shared_s), 0.0, "each flight its own",
                1e3 * statistics.median(alone_s), "same results", same,
                {"flights": nf, "load_avg_1min": _load()})]


def _descendants(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        try:
            kids = [int(c) for t in os.listdir(f"/proc/{p}/task")
                    for c in Path(f"/proc/{p}/task/{t}/children").read_text().split()]
        except OSError:
            kids = []
        out += kids
        todo += kids
    return out


def _hwm_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


def cli_sweep(args: list[str], out: Path, watch_memory: bool = False) -> dict:
    """`python -m quadlink sweep ARGS --out OUT --no-plots` as a process: its wall time, and
    with watch_memory the peak RSS of it and of every process under it (polled)."""
    cmd = [sys.executable, "-m", "quadlink", "sweep", *args, "--out", str(out), "--no-plots", "--json"]
    peaks: dict[int, float] = {}
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, MAVLINK20="1"))
    stop = threading.Event()

    def poll():
        while not stop.wait(0.2):
            for p in [proc.pid, *_descendants(proc.pid)]:
                peaks[p] = max(peaks.get(p, 0.0), _hwm_mb(p))

    poller = threading.Thread(target=poll, daemon=True)
    if watch_memory:
        poller.start()
    stdout, stderr = proc.communicate(timeout=3600)
    wall = time.perf_counter() - t0
    stop.set()
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed: {stderr[-800:]}")
    import json
    summary = json.loads(stdout)
    return {"wall_s": wall, "summary": summary, "peak_rss_mb": peaks}


def sweep_rows(quick: bool) -> list[Row]:
    """The bundled study through the CLI on every usable core: 10 000 flights (10 000 / its
    laws vehicles) and a tenth of that, and the tenth on one worker; the reference is the
    engine's batch rate in process (core-seconds a flight, shared by the workers)."""
    workers = _cores()
    core_s = engine_core_s(8 if quick else 40)
    big = 10_000 // _laws()
    big, small = (8, 2) if quick else (big, big // 10)
    rows = [Row("sweep engine: core-seconds a flight, batched, in process", "s/flight", core_s, 0.0,
                "", None, "", None, {"load_avg_1min": _load()})]
    with tempfile.TemporaryDirectory() as tmp:
        res = {}
        for label, n, w in (("big", big, workers), ("small", small, workers), ("one", small, 1))[:2 if quick else 3]:
            load = _load()
            r = cli_sweep(["robustness", "--flights", str(n), "--workers", str(w)], Path(tmp) / label)
            flown = r["summary"]["flights"] * len(r["summary"]["controllers"])
            res[label] = (r["wall_s"], flown, load)
    for label, goal in (("big", GOAL_10K_S), ("small", None), ("one", None)):
        if label not in res:
            continue
        wall, flown, load = res[label]
        w = 1 if label == "one" else workers
        ideal = flown * core_s / w  # the engine's rate shared by w workers, nothing else
        rows.append(Row(f"quadlink sweep robustness: {flown} flights on {w} worker(s), whole process",
                        "s", wall, 0.0, f"{flown} x engine core-s / {w}", ideal,
                        f"<= {goal:.0f} s (10 000 flights)" if goal and flown == 10_000 else "",
                        (wall <= goal) if goal and flown == 10_000 else None,
                        {"flights": flown, "workers": w, "per_flight_s": wall / flown,
                         "load_avg_1min_before": load}))
    per_big = res["big"][0] / res["big"][1]
    per_small = res["small"][0] / res["small"][1]
    rows.append(Row(f"  {res['small'][1]}-flight sweep, per flight, against the {res['big'][1]}-flight sweep",
                    "s/flight", per_small, 0.0, f"{res['big'][1]}-flight sweep's", per_big,
                    "within 1.2 x", per_small <= 1.2 * per_big))
    if "one" in res:
        rows.append(Row(f"  scaling 1 -> {workers} local workers ({res['small'][1]} flights)", "x",
                        res["one"][0] / res["small"][0], 0.0, "workers", float(workers), "", None))
    return rows


def sweep_dask_rows(quick: bool) -> list[Row]:
    """The same sweep on a real Dask LocalCluster (scheduler and 2 single-threaded worker
    processes over TCP on 127.0.0.1) against the local pool of 2 workers."""
    import distributed
    n = 2 if quick else 200
    with tempfile.TemporaryDirectory() as tmp:
        local = cli_sweep(["robustness", "--flights", str(n), "--workers", "2"], Path(tmp) / "local")
        with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                      host="127.0.0.1", protocol="tcp", scheduler_port=0,
                                      dashboard_address=None) as cluster:
            load = _load()
            dask = cli_sweep(["robustness", "--flights", str(n), "--scheduler", cluster.scheduler_address],
                             Path(tmp) / "dask")
            again = None if quick else cli_sweep(  # workers warm: what a long-lived cluster gives
                ["robustness", "--flights", str(n), "--scheduler", cluster.scheduler_address], Path(tmp) / "dask2")
    flown = n * _laws()
    rows = [Row(f"sweep on a 2-worker Dask LocalCluster ({flown} flights), first on new workers", "s",
                dask["wall_s"], 0.0, "local pool, 2 workers", local["wall_s"], "within 1.2 x",
                dask["wall_s"] <= 1.2 * local["wall_s"], {"load_avg_1min_before": load})]
    if again is not None:
        rows.append(Row("  the same again on the same (warm) workers", "s", again["wall_s"], 0.0,
                        "local pool, 2 workers", local["wall_s"], "within 1.2 x",
                        again["wall_s"] <= 1.2 * local["wall_s"]))
    return rows


def sweep_memory_rows(quick: bool) -> list[Row]:
    """Peak RSS of every process of a 100 000-flight sweep (100 000 / its laws vehicles, 1 s
    flights so that it runs in minutes: a flight's own memory in a batch is its compact
    record, 56 bytes a control tick, 1.7 MB for 30 s at 1 kHz, freed after the batch)."""
    vehicles = 40 if quick else 100_000 // _laws()
    with tempfile.TemporaryDirectory() as tmp:
        spec = Path(tmp) / "mem.toml"
        from quadlink.sweep.spec import resolve_spec_path
        text = resolve_spec_path("robustness").read_text()
        spec.write_text(text.replace("seed = 2026", "seed = 2026\nduration_s = 1.0\nsteady_from_s = 0.5"))
        r = cli_sweep([str(spec), "--flights", str(vehicles)], Path(tmp) / "out", watch_memory=True)
    peaks = sorted(r["peak_rss_mb"].values(), reverse=True)
    top = peaks[0] if peaks else 0.0
    return [Row(f"sweep of {vehicles * _laws()} flights: peak RSS of its largest process", "MB", top, 0.0,
                "", None, "< 1000 MB", top < 1000.0,
                {"peak_rss_mb_per_process": peaks, "wall_s": r["wall_s"], "load_avg_1min": _load()})]


# A sweep with the local pool's workers forked from the driver (argv[1] "fork": the pool as it
# was before the fork server, the engine warmed in the driver first) or as the sweep does now
# ("forkserver"); the rest is quadlink's argv.
_POOL_CLI = r"""
import multiprocessing, os, sys
from concurrent.futures import ProcessPoolExecutor
from quadlink.sweep import runner
if sys.argv.pop(1) == "fork":
    def _new_pool(self):
        from quadlink.sweep import flights
        flights.warm()
        return ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("fork"),
                                   initializer=runner._worker_init, initargs=(os.getpid(),))
    runner.LocalBackend._new_pool = _new_pool
from quadlink.cli.main import main
sys.exit(main())
"""

# Runs argv as a child and waits for every process under it (a child subreaper: the fork
# server and its workers outlive the driver by a moment), then prints the exit status, the
# driver's wall seconds and the CPU seconds of the whole tree.
_TREE = r"""
import ctypes, os, resource, subprocess, sys, time
ctypes.CDLL(None, use_errno=True).prctl(36, 1, 0, 0, 0)  # PR_SET_CHILD_SUBREAPER
t0 = time.perf_counter()
rc = subprocess.call(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
wall = time.perf_counter() - t0
while True:
    try:
        os.wait()
    except ChildProcessError:
        break
ru = resource.getrusage(resource.RUSAGE_CHILDREN)
print(rc, wall, ru.ru_utime + ru.ru_stime)
"""


def tree_cost(cmd: list[str]) -> tuple[float, float]:
    """(wall, CPU) seconds of a command and every process it starts."""
    out = subprocess.run([sys.executable, "-c", _TREE, *cmd], capture_output=True, text=True, timeout=3600,
                         env=dict(os.environ, MAVLINK20="1"), check=True)
    rc, wall, cpu = out.stdout.split()
    if rc != "0":
        raise RuntimeError(f"{' '.join(cmd)} exited with {rc}")
    return float(wall), float(cpu)


def sweep_pool_rows(quick: bool) -> list[Row]:
    """The pool's start method, what it costs: the same small sweeps through the CLI with the
    workers forked from the fork server (now) and from the driver (before), interleaved, on
    every usable core; wall per flight and CPU per flight of the whole process tree."""
    import statistics
    from quadlink.sweep.spec import load_spec
    reps = 1 if quick else 3
    cases = (("quick", 4 if quick else 20), ("robustness", 2 if quick else 50))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for spec, n in cases:
            flown = n * len(load_spec(spec).controllers)
            got = {"forkserver": [], "fork": []}
            for k in range(reps):
                for mode in got:
                    out = Path(tmp) / f"{spec}-{mode}-{k}"
                    got[mode].append(tree_cost([sys.executable, "-c", _POOL_CLI, mode, "sweep", spec, "--flights",
                                                str(n), "--out", str(out), "--no-plots", "--json"]))
            for i, what in ((0, "wall"), (1, "CPU of every process")):
                now = statistics.median(r[i] for r in got["forkserver"]) / flown
                before = statistics.median(r[i] for r in got["fork"]) / flown
                rows.append(Row(f"sweep {spec} --flights {n} ({flown} flights), {what} a flight, fork server",
                                "s/flight", now, 0.0, "workers forked from the driver", before, "", None,
                                {"load_avg_1min": _load(), "workers": _cores()}))
    return rows


SECTIONS = (sweep_share_rows, sweep_rows, sweep_dask_rows, sweep_memory_rows, sweep_pool_rows)
