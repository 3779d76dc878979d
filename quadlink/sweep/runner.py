"""Running a sweep: flights grouped into tasks (each flown as one batch: quadlink/sweep/flights.py),
tasks run on local processes or an existing Dask cluster, and each finished task written as a part.

Whatever runs it, flight i gives the same rows (its randomness depends on (seed, i) only), so
a sweep run locally, on Dask or with any number of workers makes the same dataset, and
`--resume` flies only the flights no part holds.
"""
from __future__ import annotations

import math
import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from quadlink.base.config import ConfigError

from . import storage
from .engine import ENGINE
from .flights import _base, _digest, fly, fly_one, fly_task, row_from, run_task  # noqa: F401
from .sampling import make_flight
from .spec import SweepSpec

# Guessed speed of one flight [x real time], to group flights into tasks of TASK_S seconds or
# more, so that scheduling costs (a few ms locally, ~10 ms on Dask) stay small beside a task.
REAL_TIME_FACTOR = {"python": 40.0, "compiled": 3000.0}
TASK_S = 2.0
TASKS_PER_WORKER_MIN = 4
CONNECT_TIMEOUT_S = 10.0  # ... but enough tasks to keep every worker busy to the end


class SweepError(RuntimeError):
    """The sweep could not go on (not one flight: those are rows); finished parts are kept."""


def flights_per_task(spec: SweepSpec, n_flights: int, workers: int) -> int:
    scn = _base(spec)
    flight_s = scn.timing.duration_s * len(spec.controllers) / REAL_TIME_FACTOR[ENGINE]
    by_time = max(1, math.ceil(TASK_S / flight_s))
    by_balance = max(1, n_flights // (TASKS_PER_WORKER_MIN * max(1, workers)))
    return max(1, min(by_time, by_balance)) if n_flights > workers else 1


def make_tasks(todo: list[int], per_task: int) -> list[tuple[int, ...]]:
    return [tuple(todo[k:k + per_task]) for k in range(0, len(todo), per_task)]


def _worker_init(driver_pid: int) -> None:
    """Ctrl-C belongs to the driver (it stops the sweep); a worker whose driver died (SIGKILL)
    goes too instead of flying on for nobody. A worker is a child of the pool's fork server,
    not of the driver, and the fork server lives as long as its workers do, so the worker
    watches the driver itself (a pidfd becomes readable when that process ends)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # the driver's handler is not for workers
    try:
        fd = os.pidfd_open(driver_pid)
    except (AttributeError, OSError):  # not Linux >= 5.3: orphans finish their task and find the pipe closed
        return
    import select
    import threading

    def watch():
        select.select([fd], [], [])
        os._exit(1)

    threading.Thread(target=watch, name="driver-watch", daemon=True).start()


class InlineBackend:
    """One worker: tasks flown in this process, in order (no pool to start)."""

    def run(self, spec, tasks):
        for ids in tasks:
            yield run_task(spec, ids)

    def stop(self):
        pass


class LocalBackend:
    """A local process pool. A worker that dies breaks the pool: it is rebuilt and the
    unfinished tasks are submitted again (each at most MAX_TRIES times)."""

    MAX_TRIES = 3

    def __init__(self, workers: int):
        self.workers = workers
        self.pool = None

    def _new_pool(self):
        """Workers forked from a fork server that loaded quadlink.sweep.preload: not from this
        process, which has pyarrow's threads running (a fork then can deadlock the child),
        and not spawned (each would import and load the engine again, ~1 s)."""
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["quadlink.sweep.preload"])
        return ProcessPoolExecutor(self.workers, mp_context=ctx, initializer=_worker_init,
                                   initargs=(os.getpid(),))

    def run(self, spec, tasks):
        from concurrent.futures import as_completed
        from concurrent.futures.process import BrokenProcessPool
        tries = {ids: 0 for ids in tasks}
        left = list(tasks)
        while left:
            self.pool = self._new_pool()
            futures = {self.pool.submit(run_task, spec, ids): ids for ids in left}
            for ids in left:
                tries[ids] += 1
            left = []
            for fut in as_completed(futures):
                try:
                    yield fut.result()
                except BrokenProcessPool:
                    ids = futures[fut]
                    if tries[ids] >= self.MAX_TRIES:
                        raise SweepError(f"a worker died {tries[ids]} times flying flights "
                                         f"{ids[0]}-{ids[-1]}") from None
                    left.append(ids)
            self.pool.shutdown(wait=True)
            self.pool = None
            if left:
                print(f"\nquadlink sweep: a worker died; {len(left)} unfinished task(s) are flown "
                      f"again on new workers", file=sys.stderr, flush=True)

    def stop(self):
        if self.pool is not None:
            for p in list(getattr(self.pool, "_processes", {}).values()):
                p.terminate()  # running tasks are lost, as if killed; finished parts stay
            self.pool.shutdown(wait=False, cancel_futures=True)
            self.pool = None


class DaskBackend:
    """An existing Dask distributed cluster (`dask scheduler` + `dask worker`, or
    dask-jobqueue). Dask reruns the task of a worker that died on another worker."""

    def __init__(self, address: str):
        from distributed import Client  # lazy: dask is only needed with --scheduler
        try:
            self.client = Client(address, timeout=f"{CONNECT_TIMEOUT_S}s")
        except (OSError, TimeoutError) as e:
            raise SweepError(f"--scheduler {address}: no Dask scheduler answers there ({e}); start "
                             f"one with `dask scheduler` and workers with `dask worker {address}`") from None

    def run(self, spec, tasks):
        from distributed import as_completed
        digest = spec.digest()[:12]
        futures = [self.client.submit(run_task, spec, ids, pure=False,
                                      key=f"sweep-{digest}-{ids[0]}-{ids[-1]}") for ids in tasks]
        self._futures = futures
        for fut in as_completed(futures):
            result = fut.result()
            fut.release()  # the cluster need not keep rows the driver has written
            yield result

    def stop(self):
        if getattr(self, "_futures", None):
            self.client.cancel(self._futures)

    def close(self):
        self.client.close()


@dataclass
class Outcome:
    flown: int  # flights flown by this run
    skipped: int  # flights already in the dataset (resume)
    interrupted: bool
    wall_s: float


def run_sweep(spec: SweepSpec, out: Path, *, workers: int = 1, scheduler: str | None = None,
              resume: bool = False, progress=None, per_task: int | None = None) -> Outcome:
    """Fly every flight of `spec` that OUT does not hold yet. `progress(rows)` is called with
    each finished task's rows. Ctrl-C stops the sweep and keeps every finished part."""
    out = Path(out)
    try:  # a bad base scenario or quantity fails here, not in a worker
        make_flight(spec, _base(spec), 0)
    except ValueError as e:
        if isinstance(e, ConfigError):
            raise
        raise ConfigError(f"{spec.path}: flight 0 of this sweep cannot be built: {e}") from None
    digest = _digest(spec)
    dask = DaskBackend(scheduler) if scheduler else None  # unreachable: fail before OUT is made
    lock = None
    try:
        lock = storage.open_sweep(out, spec, resume=resume)
        done = storage.done_flights(out)
    except BaseException:
        if dask is not None:
            dask.close()
        if lock is not None:
            lock.close()
        raise
    t0 = time.perf_counter()
    flown, interrupted = 0, False
    backend = dask or InlineBackend()
    try:  # from the lock on, a Ctrl-C anywhere is the interrupted outcome (the CLI's summary)
        todo = [i for i in range(spec.flights) if i not in done]
        n_workers = workers
        if dask is not None:
            n_workers = max(1, len(backend.client.scheduler_info().get("workers", {})))
        elif workers > 1 and len(todo) > 1:
            backend = LocalBackend(min(workers, len(todo)))
        tasks = make_tasks(todo, per_task or flights_per_task(spec, len(todo), n_workers))
        for ids, rows, worker_digest in backend.run(spec, tasks):
            if worker_digest != digest:
                raise SweepError(f"a worker flew flights {ids[0]}-{ids[-1]} with other configs or "
                                 f"another engine (sweep hash {worker_digest[:12]} there, "
                                 f"{digest[:12]} here): give every worker the same quadlink install")
            got = sorted((r.get("flight_id"), r.get("controller")) for r in rows)
            if got != sorted((i, c) for i in ids for c in spec.controllers):
                raise SweepError(f"the task of flights {ids[0]}-{ids[-1]} returned rows of other "
                                 f"flights or controllers")
            storage.write_part(out, spec, ids, rows)
            flown += len(ids)
            if progress is not None:
                progress(rows)
    except KeyboardInterrupt:
        interrupted = True
        backend.stop()
    except Exception as e:
        backend.stop()
        raise SweepError(f"{e if isinstance(e, SweepError) else f'{type(e).__name__}: {e}'}; the "
                         f"{len(done) + flown} flights finished are kept in {out}, and --resume "
                         f"flies the rest") from e
    finally:
        if hasattr(backend, "close"):
            backend.close()
        lock.close()
    return Outcome(flown, len(done & set(range(spec.flights))), interrupted, time.perf_counter() - t0)
