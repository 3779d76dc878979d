"""Where a compiled 30 s flight at 1 kHz goes (absmc-ext, disturbed_unknown_drag): the same
physics, disturbance and law calls the engine makes, timed in loops of their own, beside the
whole flight with its full log (simulate) and with the compact record a sweep's batch keeps.
The law's share is the whole flight less the rest. `python -m benchmarks --only engine_parts_rows`
"""
from __future__ import annotations

import statistics
import time

import numpy as np
from numba import njit

from quadlink.offline import engine as E
from sim_bridge import kernel as SK

from .core import Row


@njit(cache=True)
def _physics(ps, P, n, dt, u1, parts, idx, terms, with_dist, with_rk4):
    d = np.zeros(SK.N_D)
    xo = np.zeros(SK.N_WORK)
    SK.set_command(ps, P, u1, 0.0, 0.0, 0.0)
    for _ in range(n):
        t = ps[SK.S_T]
        if with_dist:
            SK.disturbance(t + 0.5 * dt, parts, idx, terms, d, 6)
            SK.disturbance(t + dt, parts, idx, terms, d, 12)
        if with_rk4:
            SK.rk4(ps[0:12], ps[SK.S_U:SK.S_U + 5], dt, d, P, xo)
            for i in range(12):
                ps[i] = xo[i]
        ps[SK.S_T] += dt


@njit(cache=True)
def _laws_alone(law, inp0, dt, g, mem, out, n):
    # the law's own cost a control tick: the engine's dispatch (engine._law) n times on a
    # slowly moving input near the helix's start (its memory moves on as in a flight)
    inp = inp0.copy()
    for k in range(n):
        inp[0] = inp0[0] + 1e-6 * k
        E._law(law, inp, dt, g, mem, out)


def law_rows(quick: bool) -> list[Row]:
    """Each law alone, 30 000 control ticks (a 30 s flight at 1 kHz), against the whole
    compact flight of absmc-ext: what the law's share of a tick is, law by law."""
    import controllers
    from quadlink.base.gains import build_controller
    from quadlink.offline.scenarios import load_scenario
    scn = load_scenario("disturbed_unknown_drag")
    reps = 3 if quick else 7
    inp0 = np.zeros(E.CK.N_INP)
    inp0[2] = inp0[E.CK.I_REF + 2] = 1.0
    inp0[E.CK.I_REF] = 1.0  # (the helix starts 1 m out)
    out = []
    for name in controllers.NAMES:
        ctrl = build_controller(name, scn.model, entry=False)
        law = E.law_of(ctrl)
        g, mem0 = ctrl.arrays
        res = np.zeros(E.CK.NOUT)
        _laws_alone(law, inp0, 1e-3, g, mem0.copy(), res, 10)
        times = []
        for _ in range(reps):
            mem = mem0.copy()
            t0 = time.perf_counter()
            _laws_alone(law, inp0, 1e-3, g, mem, res, 30_000)
            times.append(time.perf_counter() - t0)
        out.append((name, statistics.median(times)))
    compact = _compact_flight_s(scn, reps)
    return [Row(f"engine parts: law {name} alone, 30 000 ticks", "ms", 1e3 * t, 0.0,
                "whole flight, compact record (absmc-ext)", 1e3 * compact, "", None,
                {"ns_per_tick": 1e9 * t / 30_000}) for name, t in out]


def _compact_flight_s(scn, reps: int) -> float:
    from quadlink.base.gains import build_controller
    from quadlink.offline import metrics_kernel as MK
    times = []
    for _ in range(reps + 1):
        f = E.Flight(build_controller("absmc-ext", scn.model, entry=False), scn, duration_s=30.0,
                     keep_log=False)
        clog = np.zeros((f.n_ctrl, MK.N_CLOG))
        t0 = time.perf_counter()
        E.call_compiled(E._fly, (f.law, f.g, f.mem, f.P, f.ps, f.parts, f.idx, f.terms, *f.wind,
                                 f.t0_dist, f.traj, f.table, f.sig, f.nst, f.every, f.dt, f.dt_ctrl,
                                 f.delay, f.n_steps, f.n_steps, f.run, f.ring, f.out, f.log, clog,
                                 E.NO_XTAB, E.NO_NTAB))
        times.append(time.perf_counter() - t0)
    return statistics.median(times[1:])  # (the first loads the engine)


def engine_parts_rows(quick: bool) -> list[Row]:
    from quadlink.base.gains import build_controller
    from quadlink.offline import metrics_kernel as MK
    from quadlink.offline.scenarios import load_scenario
    scn = load_scenario("disturbed_unknown_drag")
    reps = 3 if quick else 9
    f0 = E.Flight(build_controller("absmc-ext", scn.model, entry=False), scn, duration_s=30.0)
    n, hover = f0.n_steps, scn.true_vehicle.mass_kg * scn.true_vehicle.g_m_s2

    def timed(fn):
        out = []
        for _ in range(reps):
            t0 = time.perf_counter()
            fn()
            out.append(time.perf_counter() - t0)
        return statistics.median(out)

    def loop(with_dist, with_rk4):
        ps = f0.ps.copy()
        ps[2], ps[SK.S_LANDED] = 1.0, 0.0  # in the air: the step the flight takes
        _physics(ps, f0.P, n, f0.dt, hover, f0.parts, f0.idx, f0.terms, with_dist, with_rk4)

    def flight(keep_log):
        ctrl = build_controller("absmc-ext", scn.model, entry=False)
        f = E.Flight(ctrl, scn, duration_s=30.0, keep_log=keep_log)
        clog = np.zeros((0 if keep_log else f.n_ctrl, MK.N_CLOG))
        E.call_compiled(E._fly, (f.law, f.g, f.mem, f.P, f.ps, f.parts, f.idx, f.terms, *f.wind,
                                 f.t0_dist, f.traj, f.table, f.sig, f.nst, f.every, f.dt, f.dt_ctrl,
                                 f.delay, f.n_steps, f.n_steps, f.run, f.ring, f.out, f.log, clog,
                                 E.NO_XTAB, E.NO_NTAB))

    for fn in (lambda: loop(True, True), lambda: flight(True)):
        fn()  # compiled or loaded outside the timing
    rk4 = timed(lambda: loop(False, True))
    dist = timed(lambda: loop(True, False))
    both = timed(lambda: loop(True, True))
    full = timed(lambda: flight(True))
    compact = timed(lambda: flight(False))
    ref = "whole flight, compact record"
    rows = [Row("engine parts: whole flight, full log (simulate)", "ms", 1e3 * full, 0.0, ref, 1e3 * compact, ""),
            Row("engine parts: whole flight, compact record (sweep)", "ms", 1e3 * compact, 0.0, "", None,
                "<= 12 ms", compact <= 0.012),
            Row("engine parts: RK4 physics alone, 30 000 steps", "ms", 1e3 * rk4, 0.0, ref, 1e3 * compact, ""),
            Row("engine parts: disturbance alone (2 of 3 instants a step)", "ms", 1e3 * dist, 0.0, ref,
                1e3 * compact, ""),
            Row("engine parts: physics + disturbance", "ms", 1e3 * both, 0.0, ref, 1e3 * compact, ""),
            Row("engine parts: the rest (law at 1 kHz, trajectory, noise, loop)", "ms",
                1e3 * (compact - both), 0.0, ref, 1e3 * compact, "")]
    return rows


SECTIONS = (engine_parts_rows, law_rows)
