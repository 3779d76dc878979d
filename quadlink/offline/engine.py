"""The compiled offline engine: a whole flight in one compiled call.

    fly(controller_name, scenario, **overrides) -> SimResult(metrics, log)

Inside one numba function (`_fly`): the trajectory, measurement delay and noise, the control
law (the same compiled function its Python class calls), the mixer, RK4 physics with the
disturbance and the wind, ground contact and crash detection, and logging into preallocated arrays. Nothing
crosses into Python until the flight ends (or, with `progress`, once per simulated second).
It flies exactly what quadlink.offline.simulate's Python loop flies (engine="python", kept as
the reference): tests/test_engine.py pins the two, and a recording of every scenario's
metrics, to 1e-9.

`simulate` calls `fly` by default; the sweep flies many flights at a time through the same
`_fly` (quadlink.offline.batch), and a flight alone (replay) through `fly`.
"""
from __future__ import annotations

import math
import sys
import time

import numpy as np
from numba import njit

import controllers
from controllers import jit
from controllers import kernel as CK
from sim_bridge import kernel as SK
from sim_bridge.disturbances import compile_disturbance

from quadlink.offline import metrics_kernel as MK
from quadlink.offline import noise_kernel as NK
from quadlink.offline.refs import (T_TABLE, compile_trajectory, reference, sample_table,
                                   table_trajectory)
from quadlink.offline.results import LOG_FIELDS, SimResult, finish

jit.install()  # before this module's functions are decorated (controllers/jit.py says why)

# The compiled laws the engine flies, numbered by their position in controllers.LAWS (the
# registry's, in order): a law registered in controllers/__init__.py is flown here with no
# line of this file (docs/laws.md). `_law` is built from that tuple below.
LAWS = controllers.LAWS
# log columns: where LOG_FIELDS puts them (err_m is filled afterwards)
(L_T, L_X, L_REF, L_YAW, L_ERR, L_U, L_ATT, L_RATE, L_C1, L_RHO, L_SAT, L_BIAS) = (
    LOG_FIELDS.index(f) for f in ("t", "x", "x_ref", "yaw_ref", "err_m", "thrust_n", "phi_d",
                                  "p_d", "c1_x", "rho_x", "saturated", "bias_x"))
N_LOG = len(LOG_FIELDS)
# run state: next step, rows written, noise draws used, stop (0 running, 1 the law had nothing
# to hold, 2 crashed, 3 done)
R_K, R_ROWS, R_NOISE, R_STOP = 0, 1, 2, 3
STOP_RAISE, STOP_CRASH, STOP_DONE = 1, 2, 3


def compiled_in(cls) -> bool:
    """Whether the engine has the compiled law of controller class `cls` (its `_law`)."""
    law = getattr(cls, "_law", None)
    return any(fn is law for fn in LAWS)


def law_of(ctrl) -> int:
    """The number `_fly` knows the controller's compiled law by (its class's `_law`)."""
    law = getattr(type(ctrl), "_law", None)
    for i, fn in enumerate(LAWS):
        if fn is law:
            return i
    raise TypeError(f"the compiled engine flies the laws registered in controllers/__init__.py "
                    f"({', '.join(controllers.NAMES)}), not {type(ctrl).__name__}: a law added to "
                    f"controllers.REGISTRY at run time flies engine='python' (to compile it into "
                    f"the engine, register it in controllers/__init__.py)")


@njit
def _no_law(law, inp, dt, g, mem, out):
    return CK.RAISE_INPUT  # (no such law: law_of never gives one)


def _link(number, fn, rest):
    """One link of the dispatch chain: law `number` is `fn`, any other is `rest`'s. Not cached
    on its own (numba keys a closure's cache by its captured functions, which differ in every
    process): it is compiled into the cached flight loop that calls it."""
    @njit
    def dispatch(law, inp, dt, g, mem, out):
        if law == number:
            return fn(inp, dt, g, mem, out)
        return rest(law, inp, dt, g, mem, out)
    return dispatch


def _dispatch(laws):
    """_law(law, inp, dt, g, mem, out) -> code: laws[law](inp, dt, g, mem, out), as a chain of
    comparisons numba compiles into the flight loop (a law passed in as a value would compile
    the loop once per law, and could not be cached)."""
    chain = _no_law
    for number in range(len(laws) - 1, -1, -1):
        chain = _link(number, laws[number], chain)
    return chain


_law = _dispatch(LAWS)


@njit(cache=True, nogil=True)  # (flights in threads fly at once: quadlink compare)
def _fly(law, g, mem, P, ps, parts, idx, terms, wparts, widx, wterms, t0_dist, traj, table, sig,
         nst, every, dt, dt_ctrl, delay, n_steps, k_end, run, ring, out, log, clog, xtab, ntab):
    """Steps run[R_K] .. k_end of a flight (see the module docstring); returns nothing, the
    flight's progress is in run, ps, mem, nst (the noise generator) and the log. The log is
    either `log` (N_LOG fields x control ticks: every field, for simulate) or, when `log` has
    no columns, `clog` (control ticks x metrics_kernel.N_CLOG: what the metrics need, for
    the sweep's batches). `out` holds the last command afterwards. The law is an argument,
    not a constant: one compiled function flies all of them (one cached unit to load).
    What depends only on the clock may come precomputed (`exogenous`, the same floats: a
    batch's vehicle or compare's scenario computes it once for all the laws that fly it):
    `xtab` rows 2k, 2k + 1, 2k + 2 the disturbance (columns 0-5) and the wind (6-8) at t,
    t + h/2, t + h of step k, `ntab` row n the noise added at control tick n, the reference
    as a table (traj of kind T_TABLE); empty, they are computed here."""
    inp = np.zeros(CK.N_INP)
    full = log.shape[1] > 0
    d = np.zeros(SK.N_D)
    xo = np.zeros(SK.N_WORK)
    has_dist = parts.shape[0] > 0
    has_wind = wparts.shape[0] > 0
    noisy = sig.shape[0] > 0
    x_tab = xtab.shape[0] > 0
    n_tab = ntab.shape[0] > 0
    k = int(run[R_K])
    rows = int(run[R_ROWS])
    nz = int(run[R_NOISE])
    slots = delay + 1
    reuse = False
    wreuse = False
    while k < k_end:
        if delay > 0:
            for i in range(12):
                ring[k % slots, i] = ps[i]
        if k % every == 0:
            t = ps[SK.S_T]
            src = k - delay if k >= delay else 0
            for i in range(12):
                inp[i] = ring[src % slots, i] if delay > 0 else ps[i]
            if noisy:
                for i in range(12):
                    if sig[i] != 0.0:
                        inp[i] = inp[i] + (ntab[rows, i] if n_tab else (0.0 + NK.gauss(nst) * sig[i]))
                        nz += 1
            reference(traj, table, rows, t, inp)
            code = _law(law, inp, dt_ctrl, g, mem, out)
            if code >= CK.RAISE_INPUT:
                run[R_STOP] = STOP_RAISE
                break
            SK.set_command(ps, P, out[CK.O_U1], out[CK.O_U2], out[CK.O_U3], out[CK.O_U4])
            n = rows
            if full:  # column-major: each field a contiguous array
                log[L_T, n] = t
                for i in range(12):
                    log[L_X + i, n] = ps[i]
                for i in range(3):
                    log[L_REF + i, n] = inp[CK.I_REF + i]
                log[L_YAW, n] = inp[CK.I_REF + 9]
                for i in range(4):
                    log[L_U + i, n] = out[CK.O_U1 + i]
                for i in range(3):
                    log[L_ATT + i, n] = out[CK.O_PHID + i]
                    log[L_RATE + i, n] = out[CK.O_P + i]
                for i in range(6):
                    log[L_C1 + i, n] = out[CK.O_C1 + i]
                    log[L_RHO + i, n] = out[CK.O_RHO + i]
                log[L_SAT, n] = out[CK.O_SAT]
                for i in range(6):
                    log[L_BIAS + i, n] = out[CK.O_BIAS + i]  # (NaN from a law without them)
            else:  # the error as results.log_from_columns computes it
                ex = ps[0] - inp[CK.I_REF]
                ey = ps[1] - inp[CK.I_REF + 1]
                ez = ps[2] - inp[CK.I_REF + 2]
                clog[n, MK.C_T] = t
                clog[n, MK.C_ERR] = math.sqrt(ex * ex + ey * ey + ez * ez)
                for i in range(3):
                    clog[n, MK.C_M + i] = out[CK.O_U2 + i]
                clog[n, MK.C_THR] = out[CK.O_U1]
                clog[n, MK.C_SAT] = out[CK.O_SAT]
            rows += 1
        if x_tab:  # (rows 2k .. 2k + 2: d(t + h) of one step is d(t) of the next, as below)
            r = 2 * k
            for j in range(3):
                for i in range(6):
                    d[6 * j + i] = xtab[r + j, i]
                for i in range(3):
                    d[SK.D_WIND + 6 * j + i] = xtab[r + j, 6 + i]
        elif has_dist:
            t = ps[SK.S_T]
            if reuse:  # d(t + h) of the last step is this step's d(t): t + h is the new clock
                for i in range(6):
                    d[i] = d[12 + i]
            else:
                SK.disturbance(t + t0_dist, parts, idx, terms, d, 0)
                reuse = True
            SK.disturbance(t + 0.5 * dt + t0_dist, parts, idx, terms, d, 6)
            SK.disturbance(t + dt + t0_dist, parts, idx, terms, d, 12)
        if has_wind and not x_tab:  # the same for the wind, into d[D_WIND:]
            t = ps[SK.S_T]
            w = SK.D_WIND
            if wreuse:
                for i in range(3):
                    d[w + i] = d[w + 12 + i]
            else:
                SK.disturbance(t + t0_dist, wparts, widx, wterms, d, w)
                wreuse = True
            SK.disturbance(t + 0.5 * dt + t0_dist, wparts, widx, wterms, d, w + 6)
            SK.disturbance(t + dt + t0_dist, wparts, widx, wterms, d, w + 12)
        SK.physics_step(ps, P, d, dt, xo)
        k += 1
        if ps[SK.S_CRASH] != 0.0:
            run[R_STOP] = STOP_CRASH
            break
    if k >= n_steps and run[R_STOP] == 0.0:
        run[R_STOP] = STOP_DONE
    run[R_K] = k
    run[R_ROWS] = rows
    run[R_NOISE] = nz


@njit(cache=True)
def exogenous(t_start, traj, parts, idx, terms, wparts, widx, wterms, t0, sig, nst, every, dt,
              n_steps, xtab, reftab, ntab):
    """What a flight takes from its clock alone, whatever law flies it: the disturbance and
    the wind at the three instants of every step (xtab in _fly's layout; no rows: left to
    _fly), the reference at every control tick (reftab, as refs.reference gives it) and the
    noise added there (ntab, drawn from nst; no rows: no noise). The clock runs as
    physics_step runs it (t += dt from t_start, in every branch, crashed or landed), so these
    are the floats _fly computes. traj must not be a table (T_TABLE)."""
    d = np.zeros(SK.N_D)
    inp = np.zeros(CK.N_INP)
    no_table = np.zeros((1, 12))
    t = t_start
    x = xtab.shape[0] > 0  # (none: no disturbance and no wind, or left to _fly)
    if x:
        SK.disturbance(t + t0, parts, idx, terms, d, 0)
        SK.disturbance(t + t0, wparts, widx, wterms, d, SK.D_WIND)
        for i in range(6):
            xtab[0, i] = d[i]
        for i in range(3):
            xtab[0, 6 + i] = d[SK.D_WIND + i]
    row = 0
    for k in range(n_steps):
        if k % every == 0:
            if ntab.shape[0] > 0:
                for i in range(12):
                    if sig[i] != 0.0:
                        ntab[row, i] = 0.0 + NK.gauss(nst) * sig[i]
            reference(traj, no_table, row, t, inp)
            for i in range(12):
                reftab[row, i] = inp[12 + i]
            row += 1
        if not x:
            t += dt
            continue
        SK.disturbance(t + 0.5 * dt + t0, parts, idx, terms, d, 0)
        SK.disturbance(t + 0.5 * dt + t0, wparts, widx, wterms, d, SK.D_WIND)
        SK.disturbance(t + dt + t0, parts, idx, terms, d, 6)
        SK.disturbance(t + dt + t0, wparts, widx, wterms, d, SK.D_WIND + 6)
        for j in range(2):
            for i in range(6):
                xtab[2 * k + 1 + j, i] = d[6 * j + i]
            for i in range(3):
                xtab[2 * k + 1 + j, 6 + i] = d[SK.D_WIND + 6 * j + i]
        t += dt


def noise_setup(spec):
    """(sigmas[12] or empty, the noise generator's state): the draws of MeasurementNoise(spec),
    made as the flight goes (quadlink.offline.noise_kernel)."""
    if spec.is_zero:
        return np.zeros(0), np.zeros(NK.N_STATE)
    s = spec
    sig = np.array((s.pos_m,) * 3 + (s.vel_m_s,) * 3 + (s.angle_rad,) * 3 + (s.rate_rad_s,) * 3)
    return sig, NK.initial_state(spec.seed)


def control_times(n_steps: int, every: int, dt_s: float, t0_s: float = 0.0) -> list:
    """The physics clock at each control instant, accumulated step by step as Physics does."""
    out, t = [], t0_s
    for k in range(n_steps):
        if k % every == 0:
            out.append(t)
        t += dt_s
    return out


_ENTRIES: dict = {}


def call_compiled(fn, args, what: str = "quadlink: the flight engine") -> None:
    """fn(*args) through its machine code. The first call in a process goes through numba's
    dispatcher, which loads it from the cache or compiles it (announced:
    controllers.kernel.announce_compile); later calls go to its entry point directly (the
    dispatcher types every argument again on each call)."""
    entry = _ENTRIES.get(fn)
    if entry is not None:
        entry(*args)
        return
    CK.announce_compile(what, fn, fn, *args)
    if len(fn.signatures) == 1:  # (with other argument types: through the dispatcher)
        _ENTRIES[fn] = fn.overloads[fn.signatures[0]].entry_point


_NO_CLOG = np.zeros((0, MK.N_CLOG))
NO_XTAB = np.zeros((0, 9))  # (computed as the flight goes: see _fly)
NO_NTAB = np.zeros((0, 12))


class SharedClock:
    """The clock-only inputs (`exogenous`) of flights that share them, e.g. one scenario flown
    by every law (quadlink compare): computed for the first flight that asks, read by every
    later one whose clock inputs are the same arrays; any other flight computes its own as it
    goes. Flights in threads may share one."""

    def __init__(self):
        import threading
        self._lock = threading.Lock()
        self._key = None
        self._tables = None
        self.flights = 0  # flown with the shared inputs

    def apply(self, f: "Flight") -> None:
        if f.traj[0] == T_TABLE:  # (a trajectory sampled in Python: exogenous cannot)
            return
        key = (f.ps[SK.S_T], f.every, f.dt, f.n_steps, f.t0_dist) + tuple(
            a.tobytes() for a in (f.traj, f.parts, f.idx, f.terms, *f.wind, f.sig, f.nst))
        with self._lock:
            if self._key is None:
                x_rows = 2 * f.n_steps + 1 if f.parts.shape[0] or f.wind[0].shape[0] else 0
                xtab = np.zeros((x_rows, 9))
                reftab = np.zeros((f.n_ctrl, 12))
                ntab = np.zeros((f.n_ctrl if len(f.sig) else 0, 12))
                call_compiled(exogenous, (f.ps[SK.S_T], f.traj, f.parts, f.idx, f.terms, *f.wind,
                                          f.t0_dist, f.sig, f.nst.copy(), f.every, f.dt,
                                          f.n_steps, xtab, reftab, ntab),
                              "quadlink: the flight engine")
                self._key, self._tables = key, (xtab, reftab, ntab)
            if key != self._key:
                return
            self.flights += 1
        f.xtab, f.table, f.ntab = self._tables
        f.traj = table_trajectory()


class Flight:
    """One flight's arrays, ready for `_fly`: built from a scenario, a controller and the
    overrides simulate() takes (see there)."""

    def __init__(self, ctrl, scn, *, duration_s: float, control_rate_hz: float | None = None,
                 x0=None, trajectory=None, disturbance_t0_s: float = 0.0, keep_log: bool = True):
        tm = scn.timing
        self.dt = 1.0 / tm.physics_rate_hz
        rate = tm.control_rate_hz if control_rate_hz is None else float(control_rate_hz)
        self.every = max(1, round(tm.physics_rate_hz / rate))
        self.dt_ctrl = self.every * self.dt
        self.delay = round(tm.control_delay_s / self.dt)
        self.n_steps = round(duration_s / self.dt)
        self.steady_from_s = tm.steady_from_s
        self.law = law_of(ctrl)
        self.g, self.mem = ctrl.arrays
        self.vehicle = scn.true_vehicle
        self.P = SK.vehicle_block(scn.true_vehicle)
        self.ps = np.zeros(SK.N_STATE)
        x = tuple(float(v) for v in (x0 if x0 is not None else (0.0,) * 12))
        if len(x) != 12:
            raise ValueError("initial state must have 12 entries")
        self.ps[:12] = x
        self.ps[SK.S_LANDED] = 1.0 if x[2] <= 0.0 else 0.0
        dist = compile_disturbance(scn.disturbance())
        if dist is None:
            raise TypeError("the compiled engine flies sim_bridge.disturbances models only; use engine='python'")
        self.parts, self.idx, self.terms = dist
        self.wind = compile_disturbance(scn.wind())  # (no wind: no parts)
        if self.wind is None:
            raise TypeError("the compiled engine flies sim_bridge.disturbances wind models only; use engine='python'")
        self.t0_dist = float(disturbance_t0_s)
        traj = scn.trajectory if trajectory is None else trajectory
        self.n_ctrl = n_ctrl = (self.n_steps + self.every - 1) // self.every
        self.traj = compile_trajectory(traj)
        if self.traj is None:
            self.traj = table_trajectory()
            self.table = sample_table(traj, control_times(self.n_steps, self.every, self.dt))
        else:
            self.table = np.zeros((1, 12))
        self.sig, self.nst = noise_setup(scn.noise)
        self.xtab, self.ntab = NO_XTAB, NO_NTAB  # (SharedClock.apply may give them)
        self.run = np.zeros(4)
        self.ring = np.zeros((self.delay + 1, 12))
        self.out = np.zeros(CK.NOUT)
        self.log = np.zeros((N_LOG, n_ctrl if keep_log else 0))  # (no log: a batch's flight)

    def advance(self, k_end: int) -> None:
        call_compiled(_fly, (self.law, self.g, self.mem, self.P, self.ps, self.parts, self.idx,
                             self.terms, *self.wind, self.t0_dist, self.traj, self.table, self.sig,
                             self.nst, self.every, self.dt, self.dt_ctrl, self.delay, self.n_steps,
                             min(k_end, self.n_steps), self.run, self.ring, self.out, self.log,
                             _NO_CLOG, self.xtab, self.ntab))

    @property
    def done(self) -> bool:
        return self.run[R_STOP] != 0.0

    def columns(self) -> np.ndarray:
        """The log so far, (N_LOG, control ticks flown)."""
        return self.log[:, :int(self.run[R_ROWS])]

    def crash(self):
        """(t_s, reason) or None."""
        if self.ps[SK.S_CRASH] == 0.0:
            return None
        return float(self.ps[SK.S_CRASH_T]), SK.crash_reason(int(self.ps[SK.S_CRASH]),
                                                            float(self.ps[SK.S_CRASH_V]), self.vehicle)


def fly(controller_name: str, scn, *, duration_s: float | None = None, switch: str | None = None,
        gains_path=None, progress=None, controller=None, control_rate_hz: float | None = None,
        x0=None, trajectory=None, disturbance_t0_s: float = 0.0,
        shared: SharedClock | None = None) -> SimResult:
    """One flight, compiled whole: the metrics and log of quadlink.offline.simulate.simulate
    (same arguments; see there). A `controller` given is flown in place (its memory moves on
    as if its update() had been called each tick). `shared`: the clock-only inputs shared
    with other flights (SharedClock), the same floats."""
    from quadlink.base.gains import build_controller
    wall0 = time.perf_counter()
    tm = scn.timing
    duration = tm.duration_s if duration_s is None else float(duration_s)
    if not (duration > 0 and math.isfinite(duration)):
        raise ValueError(f"duration must be a positive number of seconds, not {duration_s!r}")
    ctrl = controller or build_controller(controller_name, scn.model, switch=switch, path=gains_path,
                                         entry=False)
    f = Flight(ctrl, scn, duration_s=duration, control_rate_hz=control_rate_hz, x0=x0,
               trajectory=trajectory, disturbance_t0_s=disturbance_t0_s)
    if shared is not None:
        shared.apply(f)
    if progress is None:
        f.advance(f.n_steps)
    else:  # one simulated second at a time
        per_s = max(1, round(1.0 / f.dt))
        while not f.done:
            f.advance(int(f.run[R_K]) + per_s)
            cols = f.columns()
            if cols.shape[1]:
                progress(float(cols[L_T, -1]))
    ctrl.sync()
    crash = f.crash()
    return finish(controller_name, scn, ctrl, f.columns(), f.dt_ctrl, crash[1] if crash else None, wall0)
