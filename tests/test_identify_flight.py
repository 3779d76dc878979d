"""`quadlink identify` on seeded random bundled vehicles (tests/identify_support.py): the
identified hover thrust, thrust-path delay and lag, rate-loop delay and lag, and drag against
the vehicle's truth; the mission's bounds from the vehicle's own truth stream; a flight with
the identified profile against one told the true values (both scored on the truth); a vehicle
that does not answer on one axis is refused naming it. One vehicle in the default run (the
default run is near its time budget), the issue's twenty under QUADLINK_SOAK=1."""
from __future__ import annotations


import numpy as np
import pytest

from identify_support import (fly_helix, identify_on, random_vehicle, told_the_truth, truth_track,
                              with_profile)

from quadlink.companion.identify import fit_all
from quadlink.offline.scenarios import load_scenario

TOL = 0.15
TOL_S = 0.005
RMS_RATIO = 1.25


def check_identified(tmp_path, seed: int):
    v = random_vehicle(seed)
    res, plan = identify_on(tmp_path, v)
    assert res.profile is not None, res.refused
    f = res.fits
    th, r = f["thrust"], f["roll"]
    # the rate path: the loop's own lag is not one configured number (PID, inertia and the
    # motors together), so its mean delay is held between the delay plus the loop's own lag
    # and that plus the motors' whole lag
    lo = v.delay_s + v.rate_loop_own_tau_s
    airborne, furthest = truth_track(tmp_path / "identify" / "flight.tlog")
    print(f"\nTABLE seed {seed} | mass {v.mass_kg:.3f} kg | drag {v.drag_x:g}x | delay {1e3 * v.delay_s:.0f} ms | "
          f"motor {1e3 * v.motor_tau_s:.0f} ms | wander {v.wander_m:.3f} m | hover {th.hover_thrust:.4f}/{v.hover_thrust:.4f} | "
          f"thrust d+lag {1e3 * (th.lag.delay_s + th.lag.lag_s):.1f}/{1e3 * (v.delay_s + v.motor_tau_s):.1f} ms | "
          f"roll d {1e3 * r.delay_s:.0f} lag {1e3 * r.lag_s:.1f} (order {r.order}) sum in "
          f"[{1e3 * lo:.0f}, {1e3 * (lo + v.motor_tau_s):.0f}] ms | drag x/y/z "
          + " ".join(f"{f['drag'][a].per_s:.4g}/{v.drag_per_s(a):.4g}" for a in "xyz")
          + f" | airborne {airborne:.1f} s | furthest {furthest:.2f} m")
    assert abs(th.hover_thrust - v.hover_thrust) <= TOL * v.hover_thrust, (th.hover_thrust, v.hover_thrust)
    # the thrust path: the configured delay and the motors' lag, as one mean delay
    got, want = th.lag.delay_s + th.lag.lag_s, v.delay_s + v.motor_tau_s
    assert abs(got - want) <= max(TOL_S, TOL * want), (got, want)
    for axis in ("roll", "pitch"):
        a = f[axis]
        mean = a.delay_s + a.lag_s
        assert lo - TOL_S <= mean <= lo + v.motor_tau_s + TOL_S, (axis, mean, lo, v.motor_tau_s)
        assert a.delay_s >= v.delay_s - TOL_S, (axis, a.delay_s, v.delay_s)
    for ax in "xyz":
        got, want = f["drag"][ax].per_s, v.drag_per_s(ax)
        floor = v.drag_resolution_per_s(plan, ax)
        assert abs(got - want) <= max(floor, TOL * want), (ax, got, want, floor)
    assert airborne <= 90.0 and furthest <= 3.0, (airborne, furthest)
    return v, res


def compare_flights(tmp_path, v, res):
    model = load_scenario("nominal").model
    mine = fly_helix(tmp_path, v, "profile", **with_profile(res.profile, model))
    true = fly_helix(tmp_path, v, "truth", **told_the_truth(v, model, res.profile.law_gains("absmc-ext")))
    assert mine.exit_code == 0 and true.exit_code == 0, (mine.reason, true.reason)
    a, b = mine.metrics["truth_steady_rms_m"], true.metrics["truth_steady_rms_m"]
    print(f"truth steady RMS: profile {1e3 * a:.2f} mm, told the truth {1e3 * b:.2f} mm ({a / b:.2f} x)")
    assert a <= RMS_RATIO * b, (a, b)


@pytest.mark.slow
def test_identify_then_fly_on_a_random_vehicle(tmp_path):
    v, res = check_identified(tmp_path, 2)
    compare_flights(tmp_path, v, res)
    # a vehicle that does not answer on one axis: the same flight's log with roll stuck
    log = dict(res.flight.log)
    log["phi_dot"] = np.zeros_like(np.asarray(log["phi_dot"]))
    log["psi_dot"] = np.zeros_like(np.asarray(log["psi_dot"]))  # (roll rate = phi_dot - sin(theta) psi_dot)
    refused = fit_all(log, _plan(res), 9.81, res.flight.loop)["refused"]
    assert len(refused) >= 1 and refused[0].startswith("roll:") and "does not respond" in refused[0], refused
    # a real-time loop logs a row again when it ticked before new telemetry (PX4 SIH: 12 % of
    # rows): the same flight with every 8th row repeated fits as it did
    log = {k: np.asarray(v) for k, v in res.flight.log.items()}
    idx = np.sort(np.concatenate((np.arange(len(log["t"])), np.arange(0, len(log["t"]), 8))))
    again = fit_all({k: v[idx] for k, v in log.items()}, _plan(res), 9.81, res.flight.loop)
    assert again["refused"] == [], again["refused"]
    assert again["thrust"].hover_thrust == pytest.approx(res.fits["thrust"].hover_thrust, rel=1e-6)
    assert again["roll"].delay_s == pytest.approx(res.fits["roll"].delay_s, abs=1e-9)


def _plan(res):
    from quadlink.companion.excite import IdentPlan
    return IdentPlan()


@pytest.mark.soak
@pytest.mark.parametrize("seed", range(20))
def test_identify_soak(tmp_path, seed):
    v, res = check_identified(tmp_path, seed)
    compare_flights(tmp_path, v, res)
