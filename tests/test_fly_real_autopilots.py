"""Flights against the bundled vehicle behaving as real SITL builds do (sim.toml [estimator],
[ardupilot] rc_throttle and disarm_needs_land_complete), over UDP, in lockstep:

- ArduCopter with no pilot (RC throttle at minimum): LOITER would descend as fast as allowed
  ("Hit ground at 1.3 m/s"); the companion holds in GUIDED and lands in LAND;
- an estimator not ready for 40 s after boot, the companion started at the same moment: it
  waits, saying what is missing, and flies;
- a local origin 1.5 m above the ground (PX4's EKF): take-off, tracking and landing as usual;
- every flight ends `completed` with the autopilot's own disarm.

The hold and the touchdown are judged from the autopilot's telemetry in the flight's tlog
(tests/flight_tlog.py), the same way for any version of the companion.
"""
from __future__ import annotations

import pytest

from quadlink.companion.mission import Outcome
from quadlink.companion.offboard import fly
from flight_tlog import hold_and_touchdown
from test_fly_autopilots import start_vehicle
from test_fly_support import fly_config, sim_config_file

HOLD_ALT_M, HOLD_POS_M, TOUCHDOWN_M_S = 0.3, 0.5, 1.0


def checked(res, srv, log_dir):
    """The limits every flight here must meet; returns the tlog's figures."""
    texts = [t for _, _, t in res.events]
    assert res.outcome is Outcome.COMPLETED, (res.reason, texts[-10:])
    assert any(t.endswith("-> done (disarmed)") for t in texts), texts[-6:]
    assert not any("disarm_failed" in t for t in texts)
    ap = srv.vehicle.ap
    assert not ap.armed and srv.vehicle.physics.crash is None
    tl = hold_and_touchdown(log_dir / "flight.tlog", float(res.log["t_vehicle_s"][-1]))
    assert tl["held"] and tl["land_sent"], tl
    assert tl["hold_alt_err_m"] <= HOLD_ALT_M, tl
    assert tl["hold_pos_err_m"] <= HOLD_POS_M, tl
    assert tl["touchdown_m_s"] <= TOUCHDOWN_M_S, tl
    return tl


@pytest.mark.slow
def test_arducopter_without_a_pilot_holds_in_guided_and_lands_softly(tmp_path):
    cfg = sim_config_file(tmp_path, rc_throttle=0.0, disarm_needs_land_complete="true")
    srv, port = start_vehicle("ardupilot", cfg)
    try:
        res = fly(fly_config(port, tmp_path / "log", duration_s=6.0, mission=dict(hold_s=2.0, allow_param_write=True)))
        tl = checked(res, srv, tmp_path / "log")
        assert srv.vehicle.ap.mode_name == "LAND"
        flight = res.metrics["flight"]
        assert flight["hold"]["alt_err_max_m"] <= HOLD_ALT_M and flight["touchdown_m_s"] <= TOUCHDOWN_M_S
        assert flight["autopilot"]["profile"] == "ArduPilot" and flight["autopilot"]["version"] == "4.7.0"
        print(f"\nArduCopter, no pilot: hold {tl['hold_alt_err_m']:.3f} m height, "
              f"{tl['hold_pos_err_m']:.3f} m position; touchdown {tl['touchdown_m_s']:.2f} m/s")
    finally:
        srv.stop()


@pytest.mark.slow
@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_a_cold_estimator_is_waited_for_from_boot(autopilot, tmp_path):
    cfg = sim_config_file(tmp_path, ready_delay_s=40.0, prearm_text_interval_s=10.0,
                          disarm_needs_land_complete="true")
    srv, port = start_vehicle(autopilot, cfg)  # the companion starts as the vehicle boots
    try:
        res = fly(fly_config(port, tmp_path / "log", duration_s=4.0, mission=dict(hold_s=2.0, allow_param_write=True)))
        checked(res, srv, tmp_path / "log")
        texts = [t for _, _, t in res.events]
        progress = [t for t in texts if t.startswith("preflight: waited")]
        assert len(progress) >= 6, texts[:20]
        assert any("no LOCAL_POSITION_NED" in t and "GPS" in t for t in progress), progress[:2]
        assert any("the autopilot says: " in t for t in progress), progress
        armed_at = next(t for t, _, text in res.events if text.startswith("preflight -> arming"))
        assert armed_at >= 39.0  # on the vehicle's clock (lockstep): after its estimator was ready
    finally:
        srv.stop()


@pytest.mark.slow
def test_a_local_origin_above_the_ground_changes_nothing(tmp_path):
    results = {}
    for origin in (0.0, 1.5):
        cfg = sim_config_file(tmp_path, origin_height_m=origin)
        srv, port = start_vehicle("px4", cfg)
        try:
            res = fly(fly_config(port, tmp_path / f"log{origin}", duration_s=12.0, mission=dict(hold_s=2.0)))
            checked(res, srv, tmp_path / f"log{origin}")
            # the trajectory began at the take-off altitude above the ground (NWU z from the
            # origin, which is `origin` above the ground)
            anchor_up = float(res.log["z"][0]) + origin
            assert anchor_up == pytest.approx(1.5, abs=0.15), anchor_up
            results[origin] = res.metrics["steady_rms_error_m"]
        finally:
            srv.stop()
    assert results[1.5] == pytest.approx(results[0.0], rel=0.1), results
