"""Like for like: a law flown at rate or attitude setpoints over MAVLink, in lockstep against
the bundled vehicle (as tests/test_fly_lockstep.py flies it), and the offline twin's flight
(quadlink.offline.twin) started where the MAVLink flight started give the same steady RMS
within 5 %.

What the replay takes from the flight's log, and why (each one measured, docs/twin.md):
- the state when offboard began (the hover at the anchor, not the ground) and the anchored
  reference: the adaptive laws' gains at t = 10 s depend on the start's transient;
- the vehicle's disturbance clock then (its own simulated time, takeoff included);
- the vehicle's step count then, modulo its 4 physics steps a 250 Hz tick: which physics
  step each of its control ticks falls on against the companion's 10 ms (up to 2.7 % of
  steady RMS on nominal at attitude setpoints);
- nothing else: the thrust normalisation (the served hover thrust, times
  1 + hover_param_error), the rate limit, the attitude lead, the rate-loop delay and the
  motor lag are the vehicle's config, as the companion and the vehicle have them.

Measured within 2.1 % on every law (docs/twin.md has the table). The default run flies four
(about 14 s of the suite's CPU); every law at both setpoint levels on both scenarios is
behind the `soak` marker: QUADLINK_SOAK=1 python -m pytest -q -n 0 -m soak tests/test_twin_lockstep.py
Run with -s to see the table.
"""
from __future__ import annotations

import dataclasses

import pytest

import controllers
from quadlink.base.trajectories import anchored
from quadlink.companion.flightlog import CSV_NAME, read_csv
from quadlink.companion.mission import Outcome
from quadlink.companion.offboard import fly
from quadlink.offline import twin
from quadlink.offline.scenarios import load_scenario

from test_fly_support import STATE_COLUMNS, fly_config, sim_config_file, vehicle_thread

DURATION_S = 20.0  # steady window 10-20 s
RATE_HZ = 100.0
TOLERANCE = 0.05
RESULTS: list[dict] = []
# the vehicle's [imperfections] for the imperfect flights
IMPERFECT = dict(rate_loop_delay_s="0.01", motor_tau_s="0.015", hover_param_error="0.05")
# ... and one whose rate-loop delay moves pid's steady RMS at attitude setpoints by 11 % (a twin
# without it fails; the lag's effect on steady RMS stays < 0.1 % until a law nearly flips, so
# tests/test_twin.py pins the lag, the delay and the phase step by step instead)
LAGGY = dict(rate_loop_delay_s="0.03", motor_tau_s="0.04", hover_param_error="-0.05")
# the default run: (scenario, vehicle, controller, setpoint)
DEFAULT = (("disturbed_unknown_drag", "ideal", "absmc-ext", "rates"),
           ("disturbed_unknown_drag", "ideal", "absmc-ext", "attitude"),
           ("disturbed_unknown_drag", "imperfect", "absmc-ext", "rates"),
           ("nominal", "laggy", "pid", "attitude"))
# A 10 ms rate-loop delay flips or shakes absmc-bias and absmc-robust at rate setpoints (in
# the twin and over MAVLink alike: an unstable flight has no steady RMS to compare), so those
# two fly the imperfect vehicle without it
DELAY_INTOLERANT = ("absmc-bias", "absmc-robust")
LAG_HOVER = dict(motor_tau_s="0.015", hover_param_error="0.05")
SOAK = tuple((s, v, c, sp) for s in ("nominal", "disturbed_unknown_drag") for c in controllers.NAMES
             for v in ("ideal", "lag_hover" if c in DELAY_INTOLERANT else "imperfect")
             for sp in ("rates", "attitude") if (s, v, c, sp) not in DEFAULT)


@pytest.fixture(scope="module")
def vehicles(tmp_path_factory):
    """One lockstep vehicle per (scenario, vehicle config), made when first asked for and shared
    by its flights (each connects afresh)."""
    import contextlib
    stack = contextlib.ExitStack()
    made: dict = {}
    paths = {"ideal": None, "imperfect": sim_config_file(tmp_path_factory.mktemp("imperfect"), **IMPERFECT),
             "laggy": sim_config_file(tmp_path_factory.mktemp("laggy"), **LAGGY),
             "lag_hover": sim_config_file(tmp_path_factory.mktemp("lag_hover"), **LAG_HOVER)}

    def get(scenario: str, which: str):
        key = (scenario, which)
        if key not in made:
            config = paths[which]
            server = stack.enter_context(vehicle_thread(scenario, lockstep=True, config=config))
            made[key] = (server, twin.load_twin_vehicle(config))
        return made[key]

    with stack:
        yield get


@pytest.fixture(scope="module", autouse=True)
def report():
    yield
    if RESULTS:
        print(f"\n\nMAVLink lockstep against the offline twin, {RATE_HZ:g} Hz, steady RMS over [10, 20] s [mm]")
        for r in RESULTS:
            print(f"{r['controller']:<12} {r['scenario']:<23} {r['vehicle']:<9} {r['setpoint']:<8} "
                  f"{1e3 * r['mavlink']:9.3f} {1e3 * r['twin']:9.3f} {100 * (r['twin'] / r['mavlink'] - 1):+7.2f}%")


def twin_replay(controller: str, scenario: str, log: dict, setpoint: str, vehicle) -> dict:
    """The twin's flight from where the MAVLink flight began (module docstring)."""
    scn = load_scenario(scenario)
    timing = dataclasses.replace(scn.timing, duration_s=DURATION_S,
                                 steady_from_s=min(scn.timing.steady_from_s, DURATION_S / 2))
    scn = dataclasses.replace(scn, timing=timing)
    x0 = tuple(float(log[k][0]) for k in STATE_COLUMNS)
    ref0 = (float(log["x_ref"][0]), float(log["y_ref"][0]), float(log["z_ref"][0]))
    t_vehicle = float(log["t_vehicle_s"][0])  # its boot clock: whole 1 ms steps
    return twin.fly(controller, scn, setpoint=setpoint, vehicle=vehicle, control_rate_hz=RATE_HZ,
                    x0=x0, trajectory=anchored(scn.trajectory, ref0, float(log["yaw_ref"][0])),
                    disturbance_t0_s=t_vehicle, inner_phase=round(1000.0 * t_vehicle))


def _like_for_like(vehicles, scenario, which, controller, setpoint, tmp_path):
    server, vehicle = vehicles(scenario, which)
    cfg = fly_config(server.ports["api"], tmp_path, controller=controller, scenario=scenario,
                     setpoint=setpoint, rate_hz=RATE_HZ, duration_s=DURATION_S)
    res = fly(cfg)
    assert res.outcome is Outcome.COMPLETED, (res.reason, res.events)
    assert res.lockstep and res.metrics["flight"]["loop"]["lockstep_resends"] == 0
    mav = res.metrics["steady_rms_error_m"]
    log = read_csv(tmp_path / CSV_NAME)
    got = twin_replay(controller, scenario, log, setpoint, vehicle).metrics
    assert got.get("crash") is None and got["setpoint"] == setpoint
    tw = got["steady_rms_error_m"]
    RESULTS.append(dict(controller=controller, scenario=scenario, vehicle=which, setpoint=setpoint,
                        mavlink=mav, twin=tw))
    assert abs(tw - mav) <= TOLERANCE * mav, (controller, scenario, which, setpoint, mav, tw)


@pytest.mark.slow
@pytest.mark.parametrize("scenario,which,controller,setpoint", DEFAULT)
def test_twin_flies_what_the_mavlink_flight_flies(vehicles, scenario, which, controller, setpoint, tmp_path):
    _like_for_like(vehicles, scenario, which, controller, setpoint, tmp_path)


@pytest.mark.soak
@pytest.mark.parametrize("scenario,which,controller,setpoint", SOAK)
def test_twin_flies_what_the_mavlink_flight_flies_every_law(vehicles, scenario, which, controller,
                                                           setpoint, tmp_path):
    _like_for_like(vehicles, scenario, which, controller, setpoint, tmp_path)
