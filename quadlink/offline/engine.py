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
from controllers.absmc import ABSMC, absmc_law
from controllers.absmc_bias import ABSMCBias, absmc_bias_law
from controllers.absmc_robust import ABSMCRobust, absmc_robust_law
from controllers.bsc import BSC, bsc_law
from controllers.pid import PID, pid_law
from controllers.l1_se3 import L1SE3, l1_se3_law
from controllers.se3 import SE3, se3_law
from sim_bridge import kernel as SK
from sim_bridge.disturbances import compile_disturbance

from quadlink.offline import metrics_kernel as MK
from quadlink.offline import noise_kernel as NK
from quadlink.offline.refs import compile_trajectory, reference, sample_table, table_trajectory
from quadlink.offline.results import SimResult, finish

jit.install()  # before this module's functions are decorated (controllers/jit.py says why)

LAW_BSC, LAW_ABSMC, LAW_PID, LAW_BIAS, LAW_SE3, LAW_L1SE3, LAW_ROBUST = 0, 1, 2, 3, 4, 5, 6
# log columns, in quadlink.offline.simulate.LOG_FIELDS order (err_m is filled afterwards)
L_T, L_X, L_REF, L_YAW, L_ERR, L_U, L_ATT, L_RATE, L_C1, L_RHO, L_SAT, L_BIAS = (
    0, 1, 13, 16, 17, 18, 22, 25, 28, 34, 40, 41)
N_LOG = 47
# run state: next step, rows written, noise draws used, stop (0 running, 1 the law had nothing
# to hold, 2 crashed, 3 done)
R_K, R_ROWS, R_NOISE, R_STOP = 0, 1, 2, 3
STOP_RAISE, STOP_CRASH, STOP_DONE = 1, 2, 3


def law_of(ctrl) -> int:
    if isinstance(ctrl, ABSMCBias):  # (an ABSMC too: asked first)
        return LAW_BIAS
    if isinstance(ctrl, ABSMCRobust):  # (likewise)
        return LAW_ROBUST
    if isinstance(ctrl, BSC):
        return LAW_BSC
    if isinstance(ctrl, ABSMC):
        return LAW_ABSMC
    if isinstance(ctrl, PID):
        return LAW_PID
    if isinstance(ctrl, L1SE3):  # (an SE3 too: asked first)
        return LAW_L1SE3
    if isinstance(ctrl, SE3):
        return LAW_SE3
    raise TypeError(f"the compiled engine flies controllers.{', '.join(controllers.NAMES)}, "
                    f"not {type(ctrl).__name__}; use engine='python'")


@njit(cache=True)
def _law(law, inp, dt, g, mem, out):
    if law == LAW_BSC:
        return bsc_law(inp, dt, g, mem, out)
    if law == LAW_ABSMC:
        return absmc_law(inp, dt, g, mem, out)
    if law == LAW_BIAS:
        return absmc_bias_law(inp, dt, g, mem, out)
    if law == LAW_SE3:
        return se3_law(inp, dt, g, mem, out)
    if law == LAW_L1SE3:
        return l1_se3_law(inp, dt, g, mem, out)
    if law == LAW_ROBUST:
        return absmc_robust_law(inp, dt, g, mem, out)
    return pid_law(inp, dt, g, mem, out)


@njit(cache=True, nogil=True)  # (flights in threads fly at once: quadlink compare)
def _fly(law, g, mem, P, ps, parts, idx, terms, wparts, widx, wterms, t0_dist, traj, table, sig,
         nst, every, dt, dt_ctrl, delay, n_steps, k_end, run, ring, out, log, clog):
    """Steps run[R_K] .. k_end of a flight (see the module docstring); returns nothing, the
    flight's progress is in run, ps, mem, nst (the noise generator) and the log. The log is
    either `log` (N_LOG fields x control ticks: every field, for simulate) or, when `log` has
    no columns, `clog` (control ticks x metrics_kernel.N_CLOG: what the metrics need, for
    the sweep's batches). `out` holds the last command afterwards. The law is an argument,
    not a constant: one compiled function flies all of them (one cached unit to load)."""
    inp = np.zeros(CK.N_INP)
    full = log.shape[1] > 0
    d = np.zeros(SK.N_D)
    xo = np.zeros(SK.N_WORK)
    has_dist = parts.shape[0] > 0
    has_wind = wparts.shape[0] > 0
    noisy = sig.shape[0] > 0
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
                        inp[i] = inp[i] + (0.0 + NK.gauss(nst) * sig[i])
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
                    log[L_BIAS + i, n] = (out[CK.O_BIAS + i] if law == LAW_BIAS or law == LAW_ROBUST
                                          else math.nan)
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
        if has_dist:
            t = ps[SK.S_T]
            if reuse:  # d(t + h) of the last step is this step's d(t): t + h is the new clock
                for i in range(6):
                    d[i] = d[12 + i]
            else:
                SK.disturbance(t + t0_dist, parts, idx, terms, d, 0)
                reuse = True
            SK.disturbance(t + 0.5 * dt + t0_dist, parts, idx, terms, d, 6)
            SK.disturbance(t + dt + t0_dist, parts, idx, terms, d, 12)
        if has_wind:  # the same for the wind, into d[D_WIND:]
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
        self.run = np.zeros(4)
        self.ring = np.zeros((self.delay + 1, 12))
        self.out = np.zeros(CK.NOUT)
        self.log = np.zeros((N_LOG, n_ctrl if keep_log else 0))  # (no log: a batch's flight)

    def advance(self, k_end: int) -> None:
        call_compiled(_fly, (self.law, self.g, self.mem, self.P, self.ps, self.parts, self.idx,
                             self.terms, *self.wind, self.t0_dist, self.traj, self.table, self.sig,
                             self.nst, self.every, self.dt, self.dt_ctrl, self.delay, self.n_steps,
                             min(k_end, self.n_steps), self.run, self.ring, self.out, self.log,
                             _NO_CLOG))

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
        x0=None, trajectory=None, disturbance_t0_s: float = 0.0) -> SimResult:
    """One flight, compiled whole: the metrics and log of quadlink.offline.simulate.simulate
    (same arguments; see there). A `controller` given is flown in place (its memory moves on
    as if its update() had been called each tick)."""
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
