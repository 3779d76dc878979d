"""Offline closed loop: a controller flies the paper's model with no network at all.

The controller runs at the scenario's control rate on (optionally delayed and noisy)
measurements; the physics (sim_bridge.physics, RK4 at 1 kHz, ground contact) holds each command
until the next tick, exactly as the MAVLink vehicle does.

Two engines fly the same flight: "compiled" (default; quadlink.offline.engine, the whole loop
in one compiled call) and "python" (this module's loop over Physics and the controller's
update(), kept as the reference the compiled one is pinned to, and for controllers,
trajectories or disturbances the compiled engine does not know).
"""
from __future__ import annotations

import collections
import gc
import math
import time
from itertools import chain
from operator import attrgetter

import numpy as np

from controllers.common import new_state
from controllers.types import NonFiniteInput, State
from sim_bridge.noise import MeasurementNoise
from sim_bridge.physics import Physics

from quadlink.base.gains import build_controller
from quadlink.offline.results import LOG_FIELDS, NAN6, SimResult, finish
from quadlink.offline.scenarios import Scenario

ENGINES = ("compiled", "python")


def state_from_tuple(x) -> State:
    return new_state((x[0], x[1], x[2]), (x[3], x[4], x[5]), (x[6], x[7], x[8]), (x[9], x[10], x[11]))


def _rows(seq, width: int) -> np.ndarray:
    """An (n, width) float array from n equal-length tuples, without np.array's per-row
    inspection (build_log cost as much per tick as a fifth of the loop)."""
    seq = list(seq)
    flat = np.fromiter(chain.from_iterable(seq), dtype=float, count=len(seq) * width)
    return flat.reshape(len(seq), width)


def build_log(ts, xs, refs, cmds) -> dict:
    """Arrays keyed by LOG_FIELDS from per-tick times, true states, references and commands."""
    n = len(ts)
    cols = {"t": np.array(ts, dtype=float)}
    x = _rows(xs, 12)
    for i, name in enumerate(LOG_FIELDS[1:13]):
        cols[name] = x[:, i]
    rp = _rows(map(attrgetter("pos_w_m"), refs), 3)
    cols["x_ref"], cols["y_ref"], cols["z_ref"] = rp[:, 0], rp[:, 1], rp[:, 2]
    cols["yaw_ref"] = np.fromiter(map(attrgetter("yaw_rad"), refs), dtype=float, count=n)
    cols["err_m"] = np.sqrt(np.sum((x[:, :3] - rp) ** 2, axis=1))
    cols["thrust_n"] = np.fromiter(map(attrgetter("thrust_n"), cmds), dtype=float, count=n)
    diags = list(map(attrgetter("diag"), cmds))
    for seq, names in ((map(attrgetter("moment_b_nm"), cmds), ("mx_nm", "my_nm", "mz_nm")),
                       (map(attrgetter("att_d_euler_rad"), cmds), ("phi_d", "theta_d", "psi_d")),
                       (map(attrgetter("rate_d_b_rad_s"), cmds), ("p_d", "q_d", "r_d")),
                       ((d.c1_hat or NAN6 for d in diags), tuple(f for f in LOG_FIELDS if f.startswith("c1_"))),
                       ((d.rho or NAN6 for d in diags), tuple(f for f in LOG_FIELDS if f.startswith("rho_"))),
                       ((d.bias or NAN6 for d in diags), tuple(f for f in LOG_FIELDS if f.startswith("bias_")))):
        a = _rows(seq, len(names))
        for i, name in enumerate(names):
            cols[name] = a[:, i]
    cols["saturated"] = np.fromiter((1.0 if d.saturated else 0.0 for d in diags), dtype=float, count=n)
    return {name: cols[name] for name in LOG_FIELDS}


def simulate(controller_name: str, scn: Scenario, *, duration_s: float | None = None,
             switch: str | None = None, gains_path=None, progress=None, controller=None,
             control_rate_hz: float | None = None, x0=None, trajectory=None,
             disturbance_t0_s: float = 0.0, engine: str = "compiled", shared=None,
             setpoint: str = "torque", vehicle=None) -> SimResult:
    """Run one flight. `progress(t_s)` is called about once per simulated second.

    The keyword overrides replay a MAVLink flight offline, like for like: `x0` the vehicle's
    12-state when offboard began (default: at rest on the ground at the origin), `trajectory`
    the anchored reference it flew, `disturbance_t0_s` where the vehicle's disturbance clock
    stood then, `control_rate_hz` the flight's setpoint rate. `engine`: "compiled" (a
    controller, trajectory or disturbance it does not know falls back to "python") or
    "python". `shared`: an engine.SharedClock for flights of one scenario (compiled engine
    only; the same results, the clock-only inputs computed once). `setpoint`: "torque" (the
    law's moments to the mixer, the paper's setting) or "rates" / "attitude": the law's
    command as the companion sends it, through the bundled vehicle's inner loops
    (quadlink.offline.twin; `vehicle` a twin.TwinVehicle, default configs/sim.toml's)."""
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}; valid: {', '.join(ENGINES)}")
    kw = dict(duration_s=duration_s, switch=switch, gains_path=gains_path, progress=progress,
              controller=controller, control_rate_hz=control_rate_hz, x0=x0,
              trajectory=trajectory, disturbance_t0_s=disturbance_t0_s)
    if setpoint != "torque":
        from quadlink.offline import twin
        twin.check_setpoint(setpoint, "setpoint")
        if engine != "compiled" or not _compiled_can_fly(controller_name, controller, scn):
            raise ValueError(f"setpoint {setpoint!r} flies in the compiled engine only (a registered "
                             f"law, a sim_bridge.disturbances disturbance and wind); use setpoint='torque'")
        return twin.fly(controller_name, scn, setpoint=setpoint, vehicle=vehicle, **kw)
    if engine == "compiled" and _compiled_can_fly(controller_name, controller, scn):
        from quadlink.offline.engine import fly
        return fly(controller_name, scn, shared=shared, **kw)
    return _simulate_python(controller_name, scn, **kw)


def _compiled_can_fly(controller_name, controller, scn) -> bool:
    """The compiled engine has the law (a registered law not compiled into it flies the Python
    loop: docs/laws.md), the disturbance and the wind."""
    import controllers
    from quadlink.offline.engine import compiled_in
    from sim_bridge.disturbances import compile_disturbance
    cls = type(controller) if controller is not None else controllers.REGISTRY.get(
        controller_name, (None,))[0]
    if cls is not None and not compiled_in(cls):
        return False
    return (compile_disturbance(scn.disturbance()) is not None
            and compile_disturbance(scn.wind()) is not None)


def _simulate_python(controller_name: str, scn: Scenario, *, duration_s, switch, gains_path,
                     progress, controller, control_rate_hz, x0, trajectory,
                     disturbance_t0_s) -> SimResult:
    """The reference loop: Physics stepped from Python, the controller's update() per tick."""
    tm = scn.timing
    duration = tm.duration_s if duration_s is None else float(duration_s)
    if not (duration > 0 and math.isfinite(duration)):
        raise ValueError(f"duration must be a positive number of seconds, not {duration_s!r}")
    ctrl = controller or build_controller(controller_name, scn.model, switch=switch, path=gains_path)
    wall0 = time.perf_counter()
    dt_phys = 1.0 / tm.physics_rate_hz
    rate = tm.control_rate_hz if control_rate_hz is None else float(control_rate_hz)
    every = max(1, round(tm.physics_rate_hz / rate))
    dt_ctrl = every * dt_phys
    delay_steps = round(tm.control_delay_s / dt_phys)
    dist = scn.disturbance()
    wind = scn.wind()
    if disturbance_t0_s:  # the wind runs on the same clock
        base_dist, base_wind = dist, wind
        dist = lambda t: base_dist(t + disturbance_t0_s)  # noqa: E731
        if wind is not None:
            wind = lambda t: base_wind(t + disturbance_t0_s)  # noqa: E731
    phys = Physics(scn.true_vehicle, dist, dt_phys, x0=x0, wind=wind)
    noise = MeasurementNoise(scn.noise)
    noisy = not scn.noise.is_zero
    delayed = delay_steps > 0
    past = collections.deque(maxlen=delay_steps + 1)
    n_steps = round(duration / dt_phys)
    ts, xs, refs, cmds = [], [], [], []
    cmd = None
    next_progress = 1.0
    # bound methods hoisted out of the loop: at 1 kHz the lookups were a few % of a tick
    traj = scn.trajectory if trajectory is None else trajectory
    sample, update = traj.sample, ctrl.update
    set_command, step = phys.set_command, phys.step
    ts_append, xs_append, refs_append, cmds_append = ts.append, xs.append, refs.append, cmds.append
    # The loop makes no reference cycles, only many small records kept for the log: the
    # cyclic collector found nothing to free and cost 10-15 % of a tick walking them.
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        for k in range(n_steps):
            x = phys.x
            if delayed:
                past.append(x)
            if k % every == 0:
                t = phys.t_s
                if delayed:
                    x = past[0]
                meas = noise.apply(x) if noisy else x
                ref = sample(t)
                try:
                    cmd = update(state_from_tuple(meas), ref, dt_ctrl)
                except NonFiniteInput:
                    break
                m = cmd.moment_b_nm
                set_command(cmd.thrust_n, m[0], m[1], m[2])
                # keep references only; arrays are built once at the end (per-tick tuple
                # building cost as much as the controller)
                ts_append(t)
                xs_append(phys.x)
                refs_append(ref)
                cmds_append(cmd)
                if progress is not None and t >= next_progress:
                    progress(t)
                    next_progress += 1.0
            step()
            if phys.crash is not None:
                break
    finally:
        if gc_was_enabled:
            gc.enable()
    log = build_log(ts, xs, refs, cmds)
    cols = np.vstack([log[f] for f in LOG_FIELDS]) if ts else np.zeros((len(LOG_FIELDS), 0))
    return finish(controller_name, scn, ctrl, cols, dt_ctrl,
                  phys.crash.reason if phys.crash else None, wall0)
