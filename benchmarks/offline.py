"""Offline figures: controller update, RK4 step, simulate real-time factor, scaling."""
from __future__ import annotations

import math
import time

from .core import Row, per_call_us, repeat_s


def _hover_state_ref():
    from controllers.types import Reference, State
    from quadlink.trajectories import Helix
    s = State((1.0, 0.01, 1.0), (0.0, 0.5, 0.1), (0.01, -0.02, 0.0), (0.0, 0.0, 0.0))
    return s, Helix().sample(0.0), Reference


def controller_rows(quick: bool) -> list[Row]:
    from quadlink.gains import build_controller, controller_names
    from quadlink.scenarios import load_scenario
    scn = load_scenario("nominal")
    state, ref, _ = _hover_state_ref()
    n = 2000 if quick else 20000
    empty_us, _ = per_call_us(lambda: None, n)
    rows = []
    for name in controller_names():
        ctrl = build_controller(name, scn.model)
        med, spread = per_call_us(lambda: ctrl.update(state, ref, 1e-3), n)
        rows.append(Row(f"controller update: {name}", "us", med, spread, "empty function call",
                        empty_us, "<= 10 us", med <= 10.0))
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
    from scipy.integrate import solve_ivp
    from quadlink.scenarios import load_scenario
    from quadlink.simulate import simulate
    from sim_bridge.dynamics import derivative
    scn = load_scenario("nominal")
    dur = 10.0 if quick else 30.0
    reps = 1 if quick else 3
    p = scn.true_vehicle
    u = (p.mass_kg * p.g_m_s2 * 1.001, 1e-4, -1e-4, 1e-5, 800.0)
    x0 = (0.0, 0.0, 1.0) + (0.0,) * 9
    ivp_s, _, _ = repeat_s(lambda: solve_ivp(lambda t, y: derivative(t, y, u, p), (0.0, dur), x0,
                                             method="RK45", rtol=1e-6, atol=1e-9), reps)
    rows = []
    for ctrl in ("absmc-ext", "bsc"):
        med, spread, res = repeat_s(lambda: simulate(ctrl, scn, duration_s=dur), reps)
        rtf = dur / med
        rows.append(Row(f"offline simulate {ctrl}, {dur:.0f} s, 1 kHz ctrl+physics", "x RT", rtf,
                        rtf * spread / med, "solve_ivp RK45 rtol 1e-6, model only", dur / ivp_s,
                        ">= 100 x", rtf >= 100.0, {"wall_s": med}))
    return rows


def scaling_rows(quick: bool) -> list[Row]:
    """Cost of a simulation against duration, control rate and physics rate (three points each)."""
    import dataclasses
    from quadlink.scenarios import load_scenario
    from quadlink.simulate import simulate
    base = load_scenario("nominal")
    short = 2.0 if quick else 10.0
    rows = []

    def wall(scn, dur):
        t0 = time.perf_counter()
        simulate("absmc-ext", scn, duration_s=dur)
        return time.perf_counter() - t0

    for dur in (short, 2 * short, 4 * short):
        w = wall(base, dur)
        rows.append(Row(f"scaling: duration {dur:.0f} s (1 kHz/1 kHz)", "s wall", w, 0.0, "", None, ""))
    for rate in (100.0, 250.0, 1000.0):
        scn = dataclasses.replace(base, timing=dataclasses.replace(base.timing, control_rate_hz=rate))
        w = wall(scn, short)
        rows.append(Row(f"scaling: control {rate:.0f} Hz, {short:.0f} s, 1 kHz physics", "s wall", w, 0.0, "", None, ""))
    for prate in (1000.0, 2000.0, 4000.0):
        scn = dataclasses.replace(base, timing=dataclasses.replace(base.timing, control_rate_hz=1000.0,
                                                                   physics_rate_hz=prate))
        w = wall(scn, short)
        rows.append(Row(f"scaling: physics {prate:.0f} Hz, {short:.0f} s, 1 kHz control", "s wall", w, 0.0, "", None, ""))
    return rows


SECTIONS = (controller_rows, rk4_rows, simulate_rows, scaling_rows)
