"""Integration: every controller flies the paper's helix over MAVLink/UDP against the bundled
vehicle in lockstep, with rate setpoints and with torque setpoints, on `nominal` and
`disturbed_unknown_drag`.

Torque setpoints run the paper's full attitude laws in the companion, so a torque flight must
reproduce the offline closed loop: within 0.3 % in steady RMS (measured 0.002-0.071 % over four
runs, serial and on two workers). Like for like means the offline run at the same control
rate (100 Hz), with the disturbance clock the vehicle had when offboard began (its disturbance
runs on its own simulated time, which includes the takeoff), started from the flight's initial
state (hovering at the anchor: `offline_matched`). quadlink.offline.simulate itself (ground
start, unshifted disturbance) is printed beside it: for the adaptive controllers its
ground-start transient leaves different adaptive gains at t = 10 s.

Rate flights go through the vehicle's PX4-style rate loop instead of the laws' attitude layer.
On disturbed_unknown_drag the disturbance's response is the position layer's, which both
loops share: the rate flight's steady RMS is within 4 % of the matched torque loop (measured
-0.13 to +1.39 % over four runs). On nominal the two differ by design (the rate loop tracks
the virtual rates more tightly: 0.37-0.55 mm against 0.58-1.03 mm), so each law is held to
1.2x its own figure, which every run reproduces to the micrometre (the start is the hover at
the anchor, and nothing else varies). The goal stays: absmc-ext <= 5 cm on
disturbed_unknown_drag at 100 Hz.

The flights of a scenario share one vehicle, so each meets the disturbance at a phase that
depends on which flights ran before on that worker (absmc rates: 36.7 mm serial, 43.3 mm on
two workers); the matched run carries the same phase, the nominal bounds need none.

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
# nominal, rate setpoints: steady RMS [mm] measured (identical in four runs); bound 1.2x
RATES_NOMINAL_MM = {"bsc": 0.440, "absmc": 0.421, "absmc-ext": 0.368, "pid": 0.546}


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
          f"{'simulate':>9} {'rt x':>6} {'vs matched':>11}")
    for r in RESULTS:
        print(f"{r['controller']:<10} {r['scenario']:<23} {r['setpoint']:<8} {1e3 * r['steady']:9.3f} "
              f"{1e3 * r['matched']:9.3f} {1e3 * r['offline']:9.3f} {r['rtf']:6.1f} "
              f"{100 * (r['steady'] / r['matched'] - 1):+10.3f}%")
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
    ref = matched["steady_rms_error_m"]
    if setpoint == "torque":
        assert abs(steady - ref) <= 3e-3 * ref, (steady, ref)
    elif scenario == "nominal":
        assert steady <= 1.2e-3 * RATES_NOMINAL_MM[controller], (steady, RATES_NOMINAL_MM[controller])
    else:
        assert abs(steady - ref) <= 0.04 * ref, (steady, ref)
        if controller == "absmc-ext":
            assert steady <= 0.05
