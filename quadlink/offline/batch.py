"""Many flights in one compiled call, for the sweep: no log, the metrics computed compiled.

    fly_batch(vehicles, laws) -> [[FlightMetrics per law] per vehicle]

A vehicle is a scenario (its true vehicle, disturbance, wind, noise, timing, trajectory) with a
start state; each law of `laws` flies every vehicle (a controller builder per law, so that a
vehicle may carry its own sampled gains). The Python side only packs each vehicle's arrays
(one engine.Flight a vehicle, shared by its laws) and each law's gains and memory into flat
arrays with offsets; `_fly_batch` then flies every (vehicle, law) pair with the engine's own
loop (`engine._fly`) into a compact record and computes the metrics of
quadlink.base.metrics.compute_metrics from it (metrics_kernel: the same floats). So a flight
of a batch is the flight simulate() flies alone, bit for bit (tests/test_sweep_batch.py), at
a few microseconds of Python a flight instead of milliseconds.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from controllers import jit
from controllers import kernel as CK
from sim_bridge import kernel as SK

from quadlink.offline import engine as E
from quadlink.offline import metrics_kernel as MK
from quadlink.offline import noise_kernel as NK
from quadlink.offline import refs

jit.install()  # before this module's functions are decorated (controllers/jit.py says why)

# per-vehicle timing row
T_EVERY, T_DT, T_DT_CTRL, T_DELAY, T_STEPS, T_T0, T_STEADY, T_NCTRL = range(8)
N_T = 8
N_EST = 12  # c1_hat[6], rho[6] of the last tick


@njit(cache=True)
def _fly_batch(laws, veh, g_all, g_off, mem_all, mem_off, P_all, ps_all, parts_all, parts_off,
               idx_all, idx_off, terms_all, terms_off, wparts_all, wparts_off, widx_all, widx_off,
               wterms_all, wterms_off, traj_all, traj_off, sig_all, nsig, nst_all, tim,
               q_out, est_out, ps_out, run_out):
    """Flight f: law laws[f] on vehicle veh[f], its gains g_all[g_off[f]:g_off[f + 1]] and
    memory (moved on in place) likewise; the vehicle's arrays are rows or offset slices of the
    *_all arrays. Into q_out[f] its metrics (metrics_kernel), est_out[f] its last estimates,
    ps_out[f] its final physics state, run_out[f] its run record (engine.R_*)."""
    n_max = 1
    steps_max = 1
    for v in range(tim.shape[0]):
        n_max = max(n_max, int(tim[v, T_NCTRL]))
        steps_max = max(steps_max, int(tim[v, T_STEPS]))
    clog = np.zeros((n_max, MK.N_CLOG))
    tmp = np.zeros(3 * n_max)
    no_log = np.zeros((E.N_LOG, 0))
    table = np.zeros((1, 12))
    out = np.zeros(CK.NOUT)
    run = np.zeros(4)
    # a vehicle flown by several laws: its clock-only inputs computed once (exogenous), the
    # tables sized once for the longest flight (~10 MB for 30 s at 1 kHz)
    shared = np.zeros(tim.shape[0], dtype=np.int64)
    many = False
    for f in range(laws.shape[0]):
        shared[veh[f]] += 1
        many = many or shared[veh[f]] > 1
    xtab = np.zeros((2 * steps_max + 1 if many else 0, 9))
    reftab = np.zeros((n_max if xtab.shape[0] else 1, 12))
    ntab_all = np.zeros((n_max if xtab.shape[0] else 0, 12))
    tab_traj = np.zeros(refs.P0)  # (refs.table_trajectory(): the reference read from reftab)
    tab_traj[0] = refs.T_TABLE
    built = -1
    for f in range(laws.shape[0]):
        v = veh[f]
        ps = ps_all[v].copy()
        nst = nst_all[v].copy()
        use = shared[v] > 1
        if use and built != v:
            ntab = ntab_all if nsig[v] > 0 else ntab_all[:0]
            E.exogenous(ps[SK.S_T], traj_all[traj_off[v]:traj_off[v + 1]],
                      parts_all[parts_off[v]:parts_off[v + 1]], idx_all[idx_off[v]:idx_off[v + 1]],
                      terms_all[terms_off[v]:terms_off[v + 1]],
                      wparts_all[wparts_off[v]:wparts_off[v + 1]],
                      widx_all[widx_off[v]:widx_off[v + 1]],
                      wterms_all[wterms_off[v]:wterms_off[v + 1]], tim[v, T_T0], sig_all[v, :nsig[v]],
                      nst.copy(), int(tim[v, T_EVERY]), tim[v, T_DT], int(tim[v, T_STEPS]), xtab,
                      reftab, ntab)
            built = v
        delay = int(tim[v, T_DELAY])
        ring = np.zeros((delay + 1, 12))
        for i in range(4):
            run[i] = 0.0
        n_steps = int(tim[v, T_STEPS])
        E._fly(laws[f], g_all[g_off[f]:g_off[f + 1]], mem_all[mem_off[f]:mem_off[f + 1]],
               P_all[v], ps, parts_all[parts_off[v]:parts_off[v + 1]],
               idx_all[idx_off[v]:idx_off[v + 1]], terms_all[terms_off[v]:terms_off[v + 1]],
               wparts_all[wparts_off[v]:wparts_off[v + 1]], widx_all[widx_off[v]:widx_off[v + 1]],
               wterms_all[wterms_off[v]:wterms_off[v + 1]], tim[v, T_T0],
               tab_traj if use else traj_all[traj_off[v]:traj_off[v + 1]],
               reftab if use else table, sig_all[v, :nsig[v]], nst,
               int(tim[v, T_EVERY]), tim[v, T_DT], tim[v, T_DT_CTRL], delay, n_steps, n_steps,
               run, ring, out, no_log, clog, xtab if use else xtab[:0],
               ntab_all if use and nsig[v] > 0 else ntab_all[:0])
        rows = int(run[E.R_ROWS])
        MK.flight_metrics(clog, rows, tim[v, T_STEADY], tim[v, T_DT_CTRL], ps[SK.S_CRASH] != 0.0,
                          tmp, q_out[f])
        for i in range(6):
            est_out[f, i] = out[CK.O_C1 + i] if rows > 0 else math.nan
            est_out[f, 6 + i] = out[CK.O_RHO + i] if rows > 0 else math.nan
        for i in range(SK.N_STATE):
            ps_out[f, i] = ps[i]
        for i in range(4):
            run_out[f, i] = run[i]


@dataclass
class FlightMetrics:
    """What a sweep row takes from a flight: compute_metrics' numbers (NaN for None), the share
    of saturated ticks, the flown time, the last adaptive estimates (None without them), the
    crash's reason."""
    steady_rms_error_m: float
    steady_max_error_m: float
    rms_error_m: float
    diverged: bool
    saturation_fraction: float
    chattering: float
    effort: float
    thrust_rms_n: float
    flown_s: float
    c1_hat: list | None
    rho: list | None
    crash: str | None


class CannotBatch(Exception):
    """A vehicle the compiled engine cannot fly (a trajectory or disturbance it does not know):
    fly it alone (simulate falls back to the Python engine)."""


def _cat(arrays, width=None, dtype=np.float64):
    """(concatenation, offsets[n + 1]) of arrays along their first axis."""
    off = np.zeros(len(arrays) + 1, dtype=np.int64)
    for i, a in enumerate(arrays):
        off[i + 1] = off[i] + len(a)
    if width is None:
        cat = np.concatenate(arrays).astype(dtype) if arrays else np.zeros(0, dtype)
    else:
        cat = np.concatenate([np.asarray(a, dtype).reshape(-1, width) for a in arrays]) if arrays \
            else np.zeros((0, width), dtype)
    return np.ascontiguousarray(cat), off


def vehicle_flight(scn, ctrl, x0=None) -> E.Flight:
    """The engine's arrays of one vehicle (no log); CannotBatch if it needs the Python side."""
    try:
        f = E.Flight(ctrl, scn, duration_s=scn.timing.duration_s, x0=x0, keep_log=False)
    except TypeError as e:  # a disturbance or wind model the compiled engine does not know
        raise CannotBatch(str(e)) from None
    if f.traj[0] == 4.0:  # refs.T_TABLE: sampled in Python beforehand
        raise CannotBatch("a trajectory the compiled engine does not know")
    return f


def fly_batch(flights: list, ctrls: list[list]) -> list[list[FlightMetrics]]:
    """flights[v]: an engine.Flight (vehicle_flight); ctrls[v][j]: the controller law j flies
    on vehicle v (its gains and memory are copied, not moved on). Every (v, j) in one call."""
    laws, veh, gs, mems = [], [], [], []
    for v, row in enumerate(ctrls):
        for c in row:
            g, mem = c.arrays
            laws.append(E.law_of(c))
            veh.append(v)
            gs.append(g)
            mems.append(mem)
    nf, nv = len(laws), len(flights)
    g_all, g_off = _cat(gs)
    mem_all, mem_off = _cat(mems)
    parts_all, parts_off = _cat([f.parts for f in flights], 9)
    idx_all, idx_off = _cat([f.idx for f in flights], dtype=np.int64)
    terms_all, terms_off = _cat([f.terms for f in flights], 3)
    wparts_all, wparts_off = _cat([f.wind[0] for f in flights], 9)
    widx_all, widx_off = _cat([f.wind[1] for f in flights], dtype=np.int64)
    wterms_all, wterms_off = _cat([f.wind[2] for f in flights], 3)
    traj_all, traj_off = _cat([f.traj for f in flights])
    sig_all = np.zeros((nv, 12))
    nsig = np.zeros(nv, dtype=np.int64)
    for v, f in enumerate(flights):
        nsig[v] = len(f.sig)
        sig_all[v, :len(f.sig)] = f.sig
    nst_all = np.stack([f.nst for f in flights]) if nv else np.zeros((0, NK.N_STATE))
    tim = np.array([[f.every, f.dt, f.dt_ctrl, f.delay, f.n_steps, f.t0_dist,
                     f.steady_from_s, f.n_ctrl] for f in flights], dtype=np.float64).reshape(nv, N_T)
    P_all = np.stack([f.P for f in flights]) if nv else np.zeros((0, SK.N_VEHICLE))
    ps_all = np.stack([f.ps for f in flights]) if nv else np.zeros((0, SK.N_STATE))
    q = np.zeros((nf, MK.N_Q))
    est = np.zeros((nf, N_EST))
    ps_out = np.zeros((nf, SK.N_STATE))
    run_out = np.zeros((nf, 4))
    E.call_compiled(_fly_batch, (np.array(laws, dtype=np.int64), np.array(veh, dtype=np.int64),
                                 g_all, g_off, mem_all, mem_off, P_all, ps_all, parts_all,
                                 parts_off, idx_all, idx_off, terms_all, terms_off, wparts_all,
                                 wparts_off, widx_all, widx_off, wterms_all, wterms_off, traj_all,
                                 traj_off, sig_all, nsig, nst_all, tim, q, est, ps_out, run_out),
                    "quadlink: the batch flight engine")
    res: list[list[FlightMetrics]] = [[] for _ in flights]
    for k in range(nf):
        f = flights[veh[k]]
        c1, rho = est[k, :6].tolist(), est[k, 6:].tolist()
        crash = None
        if ps_out[k, SK.S_CRASH] != 0.0:
            crash = SK.crash_reason(int(ps_out[k, SK.S_CRASH]), float(ps_out[k, SK.S_CRASH_V]), f.vehicle)
        qk = q[k].tolist()
        res[veh[k]].append(FlightMetrics(
            qk[MK.Q_STEADY_RMS], qk[MK.Q_STEADY_MAX], qk[MK.Q_RMS], qk[MK.Q_DIVERGED] != 0.0,
            qk[MK.Q_SAT], qk[MK.Q_CHATTER], qk[MK.Q_EFFORT], qk[MK.Q_THRUST], qk[MK.Q_FLOWN],
            None if math.isnan(c1[0]) else c1, None if math.isnan(rho[0]) else rho, crash))
    return res
