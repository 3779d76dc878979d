"""Offline figures: controller update, RK4 step, simulate real-time factor (compiled engine
against the Python one in the same run), compare, first-run compilation, scaling."""
from __future__ import annotations

import math
import time

from .core import Row, per_call_us, repeat_s


def _hover_state_ref():
    from controllers.types import Reference, State
    from quadlink.base.trajectories import Helix
    s = State((1.0, 0.01, 1.0), (0.0, 0.5, 0.1), (0.01, -0.02, 0.0), (0.0, 0.0, 0.0))
    return s, Helix().sample(0.0), Reference


def controller_rows(quick: bool) -> list[Row]:
    from quadlink.base.gains import build_controller, controller_names
    from quadlink.offline.scenarios import load_scenario
    scn = load_scenario("nominal")
    state, ref, _ = _hover_state_ref()
    n = 2000 if quick else 20000
    empty_us, _ = per_call_us(lambda: None, n)
    rows = []
    for name in controller_names():
        ctrl = build_controller(name, scn.model)
        med, spread = per_call_us(lambda: ctrl.update(state, ref, 1e-3), n)
        rows.append(Row(f"controller update: {name}", "us", med, spread, "empty function call",
                        empty_us, "<= 3 us", med <= 3.0))
    return rows


def rk4_rows(quick: bool) -> list[Row]:
    from sim_bridge.dynamics import make_rk4, rk4_step
    from sim_bridge.params import VehicleParams
    p = VehicleParams()
    step = make_rk4(p)
    x = (0.1, 0.2, 1.0, 0.1, 0.1, 0.1, 0.05, 0.05, 0.1, 0.1, -0.1, 0.1)
    u = (4.8, 0.01, 0.01, 0.001, 10.0)
    n = 5000 if quick else 50000
    ref, _ = per_call_us(lambda: rk4_step(0.0, x, u, p, 1e-3), n)
    med, spread = per_call_us(lambda: step(0.0, x, u, 1e-3), n)
    from sim_bridge.physics import Physics
    ph = Physics(p)
    ph.set_command(1.1 * p.mass_kg * p.g_m_s2, 0.0, 0.0, 0.0)
    ph.run(0.2)
    pmed, pspread = per_call_us(ph.step, n)
    return [Row("physics RK4 step (fast stepper)", "us", med, spread,
                "generic tuple RK4 (rk4_step)", ref, "<= 8 us", med <= 8.0),
            Row("physics step incl. ground/crash checks", "us", pmed, pspread, "", None, "")]


def simulate_rows(quick: bool) -> list[Row]:
    """`quadlink simulate`'s flight (30 s at 1 kHz, disturbed_unknown_drag) per controller on
    the compiled engine, warm (compiled earlier in the process), against the Python engine."""
    from quadlink.offline.scenarios import load_scenario
    from quadlink.offline.simulate import simulate
    scn = load_scenario("disturbed_unknown_drag")
    dur = 10.0 if quick else 30.0
    reps = 3 if quick else 5
    simulate("bsc", scn, duration_s=1.0)  # compiled (or loaded from the cache) outside the timing
    py_s, _, _ = repeat_s(lambda: simulate("absmc-ext", scn, duration_s=dur, engine="python"), 1)
    rows = []
    for ctrl in ("bsc", "absmc", "absmc-ext", "pid"):
        med, spread, res = repeat_s(lambda: simulate(ctrl, scn, duration_s=dur), reps)
        rtf = dur / med
        rows.append(Row(f"offline simulate {ctrl}, {dur:.0f} s at 1 kHz, compiled engine", "x RT", rtf,
                        rtf * spread / med, "Python engine (absmc-ext)", dur / py_s,
                        ">= 300 x", rtf >= 300.0, {"wall_s": med}))
    return rows


def compare_rows(quick: bool) -> list[Row]:
    """`quadlink compare --scenario all`: 20 flights (4 controllers x 5 scenarios, 30 s each)
    through the command's own function, warm; the Python engine's time beside it (full run)."""
    import contextlib
    import io
    from quadlink.cli.compare import run
    from quadlink.cli.main import build_parser
    from quadlink.offline import simulate as sim_mod
    # the command's own parser, so that every option it has gets its default
    args = build_parser(("compare",)).parse_args(["compare", "--scenario", "all", "--json"])

    def compare():
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            run(args)

    compare()  # warm
    med, spread, _ = repeat_s(compare, 1 if quick else 3)
    ref = None
    if not quick:
        fast = sim_mod.simulate
        # (compare's run() takes simulate from its module at call time)
        sim_mod.simulate = lambda *a, **k: fast(*a, engine="python", **k)
        try:
            ref, _, _ = repeat_s(compare, 1)
        finally:
            sim_mod.simulate = fast
    return [Row("quadlink compare --scenario all (every scenario x controller), warm", "s", med, spread,
                "" if ref is None else "the same on the Python engine", ref, "<= 3 s", med <= 3.0)]


def compile_rows(quick: bool) -> list[Row]:
    """What a first run costs: a fresh process with an empty numba cache (NUMBA_CACHE_DIR set
    to a new directory) flies 1 s offline (`simulate`, compiling the flight engine) and builds
    one controller of each kind (the companion's path); then the same again, cached."""
    import os
    import subprocess
    import sys
    import tempfile
    code = ("import time; t = time.perf_counter()\n"
            "from quadlink.offline.scenarios import load_scenario\n"
            "from quadlink.offline.simulate import simulate\n"
            "simulate('bsc', load_scenario('nominal'), duration_s=1.0)\n"
            "t1 = time.perf_counter()\n"
            "import controllers\n"
            "[controllers.make_controller(n, controllers.ModelParams()) for n in controllers.NAMES]\n"
            "from sim_bridge.physics import Physics; from sim_bridge.params import VehicleParams\n"
            "Physics(VehicleParams()).step()\n"
            "print(t1 - t, time.perf_counter() - t1)\n")
    rows = []
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for label in ("first run (empty cache)", "second run (cached)"):
            t0 = time.perf_counter()
            out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                                 check=True, timeout=600)
            wall = time.perf_counter() - t0
            sim_s, rest_s = map(float, out.stdout.split())
            rows.append(Row(f"{label}: process, 1 s simulate, 4 controllers, physics", "s", wall, 0.0,
                            "", None, "", None, {"simulate_s": sim_s, "controllers_and_physics_s": rest_s,
                                                "stderr": out.stderr.strip()[-300:]}))
    return rows


def scaling_rows(quick: bool) -> list[Row]:
    """Cost of a simulation against duration, control rate and physics rate (three points
    each), as wall seconds and microseconds per physics step."""
    import dataclasses
    from quadlink.offline.scenarios import load_scenario
    from quadlink.offline.simulate import simulate
    base = load_scenario("nominal")
    short = 2.0 if quick else 10.0
    rows = []

    def wall(scn, dur):
        t0 = time.perf_counter()
        simulate("absmc-ext", scn, duration_s=dur)
        return time.perf_counter() - t0

    def row(label, scn, dur):
        w = wall(scn, dur)
        steps = round(dur * scn.timing.physics_rate_hz)
        ticks = round(dur * scn.timing.control_rate_hz)
        return Row(label, "s wall", w, 0.0, "", None, "",
                   extra={"us_per_physics_step": 1e6 * w / steps, "us_per_control_tick": 1e6 * w / ticks,
                          "x_real_time": dur / w})

    for dur in (short, 2 * short, 4 * short):
        rows.append(row(f"scaling: duration {dur:.0f} s (1 kHz/1 kHz)", base, dur))
    for rate in (100.0, 250.0, 1000.0):
        scn = dataclasses.replace(base, timing=dataclasses.replace(base.timing, control_rate_hz=rate))
        rows.append(row(f"scaling: control {rate:.0f} Hz, {short:.0f} s, 1 kHz physics", scn, short))
    for prate in (1000.0, 2000.0, 4000.0):
        scn = dataclasses.replace(base, timing=dataclasses.replace(base.timing, control_rate_hz=1000.0,
                                                                   physics_rate_hz=prate))
        rows.append(row(f"scaling: physics {prate:.0f} Hz, {short:.0f} s, 1 kHz control", scn, short))
    return rows


def tick_rows(quick: bool) -> list[Row]:
    """What one 1 kHz tick of the Python engine's loop (absmc-ext, nominal) is made of: each
    piece timed on its own, and the rest (loop, logging, arrays at the end) as the difference."""
    from quadlink.offline.scenarios import load_scenario
    from quadlink.offline.simulate import LOG_FIELDS, simulate, state_from_tuple
    from quadlink.base.gains import build_controller
    from sim_bridge.physics import Physics
    STATE_LOG = LOG_FIELDS[1:13]
    scn = load_scenario("nominal")
    n = 2000 if quick else 20000
    dur = 4.0 if quick else 20.0
    weight = scn.true_vehicle.mass_kg * scn.true_vehicle.g_m_s2
    ph = Physics(scn.true_vehicle, scn.disturbance(), 1e-3)
    ph.set_command(1.05 * weight, 0.0, 0.0, 0.0)
    ph.run(0.5)
    flying = Physics(scn.true_vehicle, scn.disturbance(), 1e-3, x0=ph.x)  # in the air, at hover
    flying.set_command(weight, 0.0, 0.0, 0.0)
    ctrl = build_controller("absmc-ext", scn.model)
    traj = scn.trajectory
    x = ph.x
    st, ref = state_from_tuple(x), traj.sample(0.5)
    ctrl.update(st, ref, 1e-3)
    # the controller on the inputs of a real flight (a fixed input is ~30 % cheaper: the
    # same branches and values every call)
    log = simulate("absmc-ext", scn, duration_s=2.0).log
    flight = [(state_from_tuple([float(log[f][k]) for f in STATE_LOG]), traj.sample(float(log["t"][k])))
              for k in range(len(log["t"]))]
    ctrl_f = build_controller("absmc-ext", scn.model)
    it = iter(())

    def flight_update():
        nonlocal it
        try:
            s_, r_ = next(it)
        except StopIteration:
            ctrl_f.reset()
            it = iter(flight)
            s_, r_ = next(it)
        ctrl_f.update(s_, r_, 1e-3)

    parts = [
        ("trajectory sample", lambda: traj.sample(0.5)),
        ("state record from the 12-tuple", lambda: state_from_tuple(x)),
        ("controller update (absmc-ext), inputs of a 2 s flight", flight_update),
        ("mixer + set_command", lambda: ph.set_command(4.9, 1e-3, -1e-3, 1e-4)),
        ("physics step (RK4 + ground checks)", flying.step),
    ]
    costs = [(label, *per_call_us(fn, n)) for label, fn in parts]
    if flying.crash is not None or flying.landed:
        raise RuntimeError(f"tick_rows: the hovering physics did not stay in the air ({flying.crash})")
    reps = 1 if quick else 3
    med, spread, _ = repeat_s(lambda: simulate("absmc-ext", scn, duration_s=dur, engine="python"), reps)
    tick = 1e6 * med / round(dur * 1000)
    rest = tick - sum(c for _, c, _ in costs)
    rows = [Row(f"tick: {label}", "us", c, sp, "whole tick (simulate / ticks)", tick, "",
                extra={"share_of_tick": c / tick}) for label, c, sp in costs]
    rows.append(Row("tick: rest (loop, logging, arrays, metrics)", "us", rest, 1e6 * spread / round(dur * 1000),
                    "whole tick (simulate / ticks)", tick, "", extra={"share_of_tick": rest / tick}))
    return rows


SECTIONS = (controller_rows, rk4_rows, simulate_rows, compare_rows, compile_rows, scaling_rows,
            tick_rows)  # (the fresh-process rows: benchmarks/startup.py)
