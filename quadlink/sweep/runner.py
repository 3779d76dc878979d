"""Flying a sweep: one function per flight (`fly_one`), flights grouped into tasks, tasks run on
local processes or an existing Dask cluster, and each finished task written as a part.

Whatever runs it, flight i gives the same rows (its randomness depends on (seed, i) only), so
a sweep run locally, on Dask or with any number of workers makes the same dataset, and
`--resume` flies only the flights no part holds.
"""
from __future__ import annotations

import functools
import math
import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

from quadlink.base.config import ConfigError

from . import storage
from .engine import ENGINE
from .engine import simulate as _simulate
from .sampling import check_spec, controller_for, flight_seed, make_flight, sample_values
from .spec import SweepSpec

# Guessed speed of one flight [x real time], to group flights into tasks of TASK_S seconds or
# more, so that scheduling costs (a few ms locally, ~10 ms on Dask) stay small beside a task.
REAL_TIME_FACTOR = {"python": 40.0, "compiled": 3000.0}
TASK_S = 2.0
TASKS_PER_WORKER_MIN = 4
CONNECT_TIMEOUT_S = 10.0  # ... but enough tasks to keep every worker busy to the end


class SweepError(RuntimeError):
    """The sweep could not go on (not one flight: those are rows); finished parts are kept."""


@functools.lru_cache(maxsize=4)
def _base(spec: SweepSpec):
    scn = spec.scenario()
    check_spec(spec, scn)
    return scn


@functools.lru_cache(maxsize=4)
def _digest(spec: SweepSpec) -> str:
    return spec.digest()


@functools.lru_cache(maxsize=8)
def _flight(spec: SweepSpec, flight_id: int):
    """Built once for all the controllers of a task (~0.6 ms for 17 quantities: a tenth of a
    compiled flight)."""
    return make_flight(spec, _base(spec), flight_id)


def fly(spec: SweepSpec, flight_id: int, controller: str):
    """Flight `flight_id` of `spec` flown by `controller`: (Flight, SimResult)."""
    flight = _flight(spec, flight_id)
    kw = {}  # only what the flight changes, so that any engine with simulate()'s API flies it
    if flight.x0 is not None:
        kw["x0"] = flight.x0
    ctrl = controller_for(flight, controller, entry=False)  # the engine flies its arrays
    if ctrl is not None:
        kw["controller"] = ctrl
    return flight, _simulate(controller, flight.scenario, **kw)


def _num(v) -> float:
    return math.nan if v is None else float(v)


def metrics_of(res):
    """The FlightMetrics of a flight flown alone (SimResult): what its sweep row takes."""
    from quadlink.offline.batch import FlightMetrics
    m, log = res.metrics, res.log
    sat = log.get("saturated")
    est = m.get("estimates") or {}
    return FlightMetrics(
        _num(m["steady_rms_error_m"]), _num(m["steady_max_error_m"]), _num(m["rms_error_m"]),
        bool(m["diverged"]), float(sat.mean()) if sat is not None and len(sat) else math.nan,
        _num(m["chattering"]), _num(m["effort"]), _num(m["thrust_rms_n"]), _num(m["duration_s"]),
        est.get("c1_hat"), est.get("rho"), m.get("crash"))


def row_from(spec: SweepSpec, flight, controller: str, res=None, error: str | None = None) -> dict:
    """One Parquet row: the flight, its sampled values and the flight's metrics (`res`: a
    SimResult, or the FlightMetrics of a batch)."""
    row = {"flight_id": flight.flight_id, "controller": controller, "sweep_seed": spec.seed,
           "flight_seed": flight.flight_seed, **flight.values}
    if res is None:  # the flight raised: a row that says so, not a dead sweep
        row.update({name: math.nan for name, _ in storage.METRIC_COLUMNS})
        row.update(diverged=True, crashed=False, crash=None, error=error)
        return row
    fm = metrics_of(res) if hasattr(res, "log") else res
    row.update({
        "steady_rms_error_m": fm.steady_rms_error_m, "steady_max_error_m": fm.steady_max_error_m,
        "rms_error_m": fm.rms_error_m, "diverged": fm.diverged, "crashed": fm.crash is not None,
        "crash": fm.crash, "error": None, "saturation_fraction": fm.saturation_fraction,
        "chattering": fm.chattering, "effort": fm.effort, "thrust_rms_n": fm.thrust_rms_n,
        "flown_s": fm.flown_s,
    })
    for key, vals in (("c1_hat", fm.c1_hat), ("rho", fm.rho)):
        vals = vals or [math.nan] * 6
        row.update({f"{key}_{a}": float(v) for a, v in zip(storage.AXES, vals)})
    return row


def fly_one(spec: SweepSpec, flight_id: int, controller: str) -> dict:
    """The row of one flight by one controller, flown alone. A flight that raises is a row
    with `error` set (and diverged), so one bad corner of the space cannot stop a sweep of
    thousands."""
    try:
        flight, res = fly(spec, flight_id, controller)
    except Exception as e:  # noqa: BLE001 - recorded in the row, counted in the summary
        # from the sampled values alone: building the flight may be what raised
        flight = SimpleNamespace(flight_id=flight_id, flight_seed=flight_seed(spec.seed, flight_id),
                                 values=sample_values(spec, flight_id))
        return row_from(spec, flight, controller, error=f"{type(e).__name__}: {e}")
    return row_from(spec, flight, controller, res)


def fly_task(spec: SweepSpec, flight_ids) -> list[dict]:
    """The rows of every controller of the sweep on each flight (flight by flight, controller
    by controller), flown as one batch: one compiled call for them all. A flight the batch
    cannot take (the compiled engine does not know its trajectory or disturbance, or building
    it raised) is flown alone by fly_one, which makes its rows (or its error rows) as always."""
    from quadlink.base.gains import build_controller
    from quadlink.offline import batch
    base = _base(spec)
    batched, vehicles, ctrls = {}, [], []
    for i in flight_ids:
        try:
            flight = make_flight(spec, base, i)
            row = [controller_for(flight, c, entry=False)
                   or build_controller(c, flight.scenario.model, entry=False) for c in spec.controllers]
            vehicles.append(batch.vehicle_flight(flight.scenario, row[0], flight.x0))
        except Exception:  # noqa: BLE001 - flown alone below, where its error becomes its row
            continue
        ctrls.append(row)
        batched[i] = (len(ctrls) - 1, flight)
    try:
        done = batch.fly_batch(vehicles, ctrls) if vehicles else []
    except Exception:  # noqa: BLE001 - each flight alone, where an error becomes its rows
        batched = {}
    rows = []
    for i in flight_ids:
        if i not in batched:
            rows += [fly_one(spec, i, c) for c in spec.controllers]
            continue
        v, flight = batched[i]
        rows += [row_from(spec, flight, c, fm) for c, fm in zip(spec.controllers, done[v])]
    return rows


def run_task(spec: SweepSpec, flight_ids: tuple[int, ...]):
    """Every controller of the sweep on each flight of the task (a worker's unit of work).
    Returns the ids, the rows, and the worker's own hash of the sweep: a worker whose configs
    or engine differ from the driver's would make other rows."""
    return flight_ids, fly_task(spec, flight_ids), _digest(spec)


def flights_per_task(spec: SweepSpec, n_flights: int, workers: int) -> int:
    scn = _base(spec)
    flight_s = scn.timing.duration_s * len(spec.controllers) / REAL_TIME_FACTOR[ENGINE]
    by_time = max(1, math.ceil(TASK_S / flight_s))
    by_balance = max(1, n_flights // (TASKS_PER_WORKER_MIN * max(1, workers)))
    return max(1, min(by_time, by_balance)) if n_flights > workers else 1


def make_tasks(todo: list[int], per_task: int) -> list[tuple[int, ...]]:
    return [tuple(todo[k:k + per_task]) for k in range(0, len(todo), per_task)]


def _worker_init() -> None:
    """Ctrl-C belongs to the driver (it stops the sweep); a worker whose driver died (SIGKILL)
    goes too instead of flying on for nobody."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # the driver's handler is not for workers
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_PDEATHSIG = 1
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
        if os.getppid() == 1:  # the driver died before prctl took effect
            os._exit(1)
    except (OSError, AttributeError):
        pass  # not Linux: orphans finish their task and find the pipe closed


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
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor
        return ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("fork"),
                                   initializer=_worker_init)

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
    todo = [i for i in range(spec.flights) if i not in done]
    n_workers = workers
    if dask is not None:
        backend = dask
        n_workers = max(1, len(backend.client.scheduler_info().get("workers", {})))
    elif workers <= 1 or len(todo) <= 1:
        backend = InlineBackend()
    else:
        backend = LocalBackend(min(workers, len(todo)))
    tasks = make_tasks(todo, per_task or flights_per_task(spec, len(todo), n_workers))
    t0 = time.perf_counter()
    flown, interrupted = 0, False
    try:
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
