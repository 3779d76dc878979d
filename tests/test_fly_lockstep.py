"""Integration: every controller flies the paper's helix over MAVLink/UDP against the bundled
vehicle in lockstep, with rate setpoints and with torque setpoints, on `nominal` and
`disturbed_unknown_drag`.

Torque setpoints run the paper's full attitude laws in the companion, so a torque flight must
reproduce the offline closed loop within 20 % in steady RMS. Like for like means the offline
run at the same control rate (100 Hz), with the disturbance clock the vehicle had when offboard
began (its disturbance runs on its own simulated time, which includes the takeoff), started
from the flight's initial state (hovering at the anchor: `offline_matched`). quadlink.offline.simulate
itself (ground start, unshifted disturbance) is printed beside it: for the adaptive
controllers its ground-start transient leaves different adaptive gains at t = 10 s. Rate flights go through the
vehicle's PX4-style rate loop: their steady RMS is reported; the goal is absmc-ext <= 5 cm on
disturbed_unknown_drag at 100 Hz.

Run with -s to see the table of numbers.
"""
from __future__ import annotations

import pytest

from quadlink.companion.flightlog import CSV_NAME, read_csv
from quadlink.companion.mission import Outcome
from quadlink.companion.offboard import fly

from test_fly_support import fly_config, offline_matched, offline_reference, vehicle_thread

CONTROLLERS = ("bsc", "absmc", "absmc-ext", "pid", "se3", "l1-se3", "absmc-robust")
# the laws beyond the paper's fly one scenario each (the harder one), at torque and rates: a
# lockstep flight costs a second or more of the suite's time
ONE_SCENARIO = {"se3": "disturbed_unknown_drag", "l1-se3": "disturbed_unknown_drag",
                "absmc-robust": "disturbed_unknown_drag"}
SCENARIOS = ("nominal", "disturbed_unknown_drag")
DURATION_S = 20.0  # steady window 10-20 s
RESULTS: list[dict] = []


@pytest.fixture(scope="module", params=SCENARIOS)
def vehicle(request):
    """One lockstep vehicle per scenario, shared by its flights (each connects afresh)."""
    with vehicle_thread(request.param, lockstep=True) as server:
        yield request.param, server


@pytest.fixture(scope="module", autouse=True)
def report():
    yield
    if not RESULTS:
        return
    print("\n\nMAVLink lockstep flights, 100 Hz, helix, steady RMS over t in [10, 20] s [mm]")
    print(f"{'controller':<10} {'scenario':<23} {'setpoint':<8} {'MAVLink':>9} {'matched':>9} "
          f"{'simulate':>9} {'rt x':>6}")
    for r in RESULTS:
        print(f"{r['controller']:<10} {r['scenario']:<23} {r['setpoint']:<8} {1e3 * r['steady']:9.3f} "
              f"{1e3 * r['matched']:9.3f} {1e3 * r['offline']:9.3f} {r['rtf']:6.1f}")
    print("matched: the offline loop at 100 Hz from the flight's initial state with the vehicle's "
          "disturbance clock; simulate: quadlink.offline.simulate at 100 Hz (ground start)")


@pytest.mark.slow
@pytest.mark.parametrize("setpoint", ["torque", "rates"])
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_lockstep_flight(vehicle, controller, setpoint, tmp_path):
    scenario, server = vehicle
    if ONE_SCENARIO.get(controller, scenario) != scenario:
        pytest.skip(f"{controller} flies {ONE_SCENARIO[controller]} only (suite time)")
    cfg = fly_config(server.ports["api"], tmp_path, controller=controller, scenario=scenario,
                     setpoint=setpoint, rate_hz=100.0, duration_s=DURATION_S)
    res = fly(cfg)
    assert res.outcome is Outcome.COMPLETED, (res.reason, res.events)
    assert res.lockstep
    m = res.metrics
    assert not m["diverged"] and m["steady_rms_error_m"] is not None
    assert m["flight"]["loop"]["lockstep_resends"] == 0
    log = read_csv(tmp_path / CSV_NAME)
    assert len(log["t"]) == pytest.approx(DURATION_S * 100, abs=2)
    offline = offline_reference(controller, scenario, rate_hz=100.0, duration_s=DURATION_S)
    matched = offline_matched(controller, scenario, log, rate_hz=100.0, duration_s=DURATION_S)
    steady = m["steady_rms_error_m"]
    RESULTS.append({"controller": controller, "scenario": scenario, "setpoint": setpoint,
                    "steady": steady, "offline": offline["steady_rms_error_m"],
                    "matched": matched["steady_rms_error_m"],
                    "rtf": m["flight"]["loop"]["realtime_factor"]})
    # the vehicle landed and disarmed before the companion said "completed"
    assert not server.vehicle.ap.armed and server.vehicle.state.landed
    if setpoint == "torque":
        ref = matched["steady_rms_error_m"]
        assert abs(steady - ref) <= 0.2 * ref, (steady, ref)
    if setpoint == "rates" and controller == "absmc-ext" and scenario == "disturbed_unknown_drag":
        assert steady <= 0.05
