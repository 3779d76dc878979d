"""Flying a sweep's flights, in a worker: one task's flights as one batch (`fly_task`), or one
flight alone (`fly_one`, what replay and a flight the batch cannot take use).

This module imports no pyarrow (a worker process need not load it: the driver writes the
parts) and nothing that starts threads, so the local pool's fork server can load it, and the
compiled engine (`warm`), before it forks the workers.
"""
from __future__ import annotations

import functools
import math
from types import SimpleNamespace

from .engine import simulate as _simulate
from .sampling import check_spec, controller_for, flight_seed, make_flight, sample_values
from .spec import SweepSpec

AXES = ("x", "y", "z", "phi", "theta", "psi")  # storage.AXES: the estimates' column suffixes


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
    if spec.setpoint != "torque":  # (through the bundled vehicle's loops: quadlink.offline.twin)
        kw["setpoint"] = spec.setpoint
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
        from . import storage  # (the error rows only: pyarrow stays out of the flying path)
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
        row.update({f"{key}_{a}": float(v) for a, v in zip(AXES, vals)})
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
    if spec.setpoint != "torque":  # the batch flies torque only: each twin flight alone
        return [fly_one(spec, i, c) for i in flight_ids for c in spec.controllers]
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


def warm() -> None:
    """Load the batch engine's machine code now (a one-flight batch of 10 ms): in the fork
    server, so that every worker forked from it starts with it loaded."""
    import dataclasses
    from quadlink.base.gains import build_controller
    from quadlink.offline import batch
    from quadlink.offline.scenarios import load_scenario
    scn = load_scenario("nominal")
    scn = dataclasses.replace(scn, timing=dataclasses.replace(scn.timing, duration_s=0.01))
    ctrl = build_controller("bsc", scn.model, entry=False)
    batch.fly_batch([batch.vehicle_flight(scn, ctrl)], [[ctrl]])
