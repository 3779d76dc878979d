"""The behaviours of tests/test_vehicle_behaviours.py seen over real UDP on 127.0.0.1 by a
pymavlink client, as a companion would see them: estimator readiness (PX4 and ArduCopter,
the latter's EKF_STATUS_REPORT decoded with the ardupilotmega dialect), a reboot's silence
and restarted clock, a brown-out in flight, ArduCopter's LAND self-disarm with the
land-complete disarm rule, and the configured version with PX4 1.15's torque rejection.

Flights run at --speed 5-10 (the waits are wall-clock and bounded); the reboot runs in real
time, since its silence is what is measured.
"""
import os
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as apm  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from sim_bridge.server import VehicleServer  # noqa: E402
from test_vehicle_behaviours import config  # noqa: E402
from test_vehicle_udp import Client, rates  # noqa: E402

ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
ACCEPTED, FAILED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_FAILED
NAN = float("nan")


@pytest.fixture
def serve():
    """serve(cfg, speed=..., lockstep=...) -> (server, client on the link a companion uses):
    PX4's API link, or ArduCopter's UDP link (its TCP link is the other one)."""
    made = []

    def make(cfg, speed=1.0, lockstep=False):
        client = Client()
        if cfg.autopilot == "px4":
            cfg = cfg.with_ports(api_bind_port=0, gcs_bind_port=0, api_remote_port=client.port,
                                 gcs_remote_port=client.port)
            link = "api"
        else:
            client.mav = apm.MAVLink(None, srcSystem=245, srcComponent=191)  # EKF_STATUS_REPORT
            client.mav.robust_parsing = True
            cfg = cfg.with_ports(tcp_port=0, udp_bind_port=0, udp_remote_port=client.port)
            link = "gcs"
        srv = VehicleServer(cfg, speed=speed, lockstep=lockstep)
        client.dst = ("127.0.0.1", srv.ports[link])
        made.append((srv, client))
        srv.start()
        client.wait_type("HEARTBEAT", 3.0)
        return srv, client

    yield make
    for srv, client in made:
        srv.stop()
        client.close()
        assert srv.vehicle.handler_errors == 0, srv.vehicle.last_error


def _pump_for(client, wall_s):
    end = time.monotonic() + wall_s
    out = []
    while time.monotonic() < end:
        out += client.pump(0.02)
    return out


def test_px4_reports_no_local_position_and_refuses_arming_until_the_estimator_is_ready(serve):
    srv, c = serve(config("px4", estimator=dict(ready_delay_s=20.0, prearm_text_interval_s=5.0)), speed=10.0)
    got = _pump_for(c, 1.0)  # 10 s simulated
    assert "LOCAL_POSITION_NED" not in c.counts and "HOME_POSITION" not in c.counts
    assert any(m.get_type() == "ATTITUDE" for m in got)  # the attitude estimate is there
    assert any(t.startswith("Preflight Fail: ") for t in c.texts), c.texts
    ack = c.command(400, 1)
    assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED and "Preflight Fail" in c.texts[-1]
    assert not c.last["SYS_STATUS"].onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_GPS
    lp = c.wait_type("LOCAL_POSITION_NED", 3.0)  # at 20 s simulated
    assert lp.time_boot_ms >= 20000
    assert c.command(400, 1).result == ACCEPTED
    assert c.wait_type("HEARTBEAT", 2.0, lambda m: m.base_mode & ARMED)


def test_arducopter_gps_fix_rises_ekf_status_report_and_prearm_texts(serve):
    srv, c = serve(config("ardupilot", estimator=dict(ready_delay_s=12.0)), speed=10.0)
    _pump_for(c, 1.6)  # 16 s simulated
    gps = [m for m in c.inbox if m.get_type() == "GPS_RAW_INT"]
    fixes = [m.fix_type for m in gps]
    assert fixes and fixes[0] < mavlink.GPS_FIX_TYPE_3D_FIX and fixes[-1] == mavlink.GPS_FIX_TYPE_3D_FIX
    ekf = [m for m in c.inbox if m.get_type() == "EKF_STATUS_REPORT"]
    assert len(ekf) >= 10
    assert not ekf[0].flags & apm.EKF_POS_HORIZ_ABS and ekf[-1].flags & apm.EKF_POS_HORIZ_ABS
    assert any(t.startswith("PreArm: ") for t in c.texts), c.texts
    assert "Position estimate ready" in c.texts
    assert "LOCAL_POSITION_NED" in c.counts


def test_a_reboot_goes_silent_then_comes_back_with_the_clock_from_zero(serve):
    srv, c = serve(config("px4", reboot=dict(outage_s=1.0)))
    _pump_for(c, 1.5)
    t_before = c.last["ATTITUDE"].time_boot_ms
    assert t_before > 1000
    assert c.command(246, 1).result == ACCEPTED
    t0 = time.monotonic()
    c.inbox.clear()
    hb = c.wait_type("HEARTBEAT", 3.0)
    gap = time.monotonic() - t0
    assert 0.8 <= gap <= 2.0, gap  # ~1 s without a heartbeat
    att = c.wait_type("ATTITUDE", 1.0)
    assert att.time_boot_ms < 500 < t_before  # time_boot_ms restarted
    assert not hb.base_mode & ARMED and srv.vehicle.boots == 1


def test_a_brownout_in_flight_sends_the_clock_backwards(serve):
    srv, c = serve(config("px4", reboot=dict(outage_s=0.5)), speed=5.0)
    assert c.command(400, 1).result == ACCEPTED
    assert c.command(22, 0, 0, 0, 0, 0, 0, NAN).result == ACCEPTED
    c.wait_type("LOCAL_POSITION_NED", 6.0, lambda m: m.z < -2.3)
    t_before = c.last["LOCAL_POSITION_NED"].time_boot_ms
    srv.brownout()
    c.inbox.clear()
    lp = c.wait_type("LOCAL_POSITION_NED", 3.0, lambda m: m.time_boot_ms < t_before)
    assert lp.time_boot_ms < 1000 < t_before
    hb = c.wait_type("HEARTBEAT", 2.0)
    assert not hb.base_mode & ARMED  # it boots disarmed, wherever it is


def test_arducopter_land_refuses_an_early_disarm_then_disarms_itself(serve):
    cfg = config("ardupilot", ardupilot=dict(disarm_needs_land_complete=True))
    srv, c = serve(cfg, speed=5.0)
    mode = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert c.command(176, mode, 4).result == ACCEPTED  # GUIDED
    assert c.command(400, 1).result == ACCEPTED
    assert c.command(22, 0, 0, 0, 0, 0, 0, 2.0).result == ACCEPTED
    c.wait_type("EXTENDED_SYS_STATE", 6.0, lambda m: m.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR)
    c.wait_type("GLOBAL_POSITION_INT", 6.0, lambda m: m.relative_alt > 1900)
    assert c.command(176, mode, 9).result == ACCEPTED  # LAND
    c.wait_type("EXTENDED_SYS_STATE", 2.0, lambda m: m.landed_state == mavlink.MAV_LANDED_STATE_LANDING)
    ack = c.command(400, 0)
    assert ack.result == FAILED and "not landed" in c.texts[-1]
    c.wait_type("EXTENDED_SYS_STATE", 10.0, lambda m: m.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND)
    hb = c.wait_type("HEARTBEAT", 3.0, lambda m: not m.base_mode & ARMED)
    assert hb.custom_mode == 9 and not srv.vehicle.ap.armed  # disarmed by itself, still in LAND


def test_px4_1_15_version_and_its_torque_rejection_over_udp(serve):
    cfg = config("px4", identity=dict(px4_version="1.15.4"))
    srv, c = serve(cfg, lockstep=True)
    assert c.command(512, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION).result == ACCEPTED
    av = c.wait_type("AUTOPILOT_VERSION", 2.0)
    assert av.flight_sw_version >> 8 == (1 << 16) | (15 << 8) | 4
    torque = mavlink.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [0.0] * 8)
    for _ in range(3):
        c.send(torque)  # rejected, but each is still a lockstep step
    c.send(rates(thrust=0.0))
    c.wait_type("LOCAL_POSITION_NED", 2.0, lambda m: m.time_boot_ms >= 40)
    assert srv.vehicle.ap.stats.setpoints_rejected == 3 and srv.vehicle.ap.stats.setpoints_accepted == 1
    said = [t for t in c.texts if "SET_ACTUATOR_CONTROL_TARGET" in t]
    assert len(said) == 1 and "PX4 1.15.4" in said[0], c.texts


def _arducopter_takeoff(c, alt=4.0):
    mode = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert c.command(176, mode, 4).result == ACCEPTED  # GUIDED
    assert c.command(400, 1).result == ACCEPTED
    assert c.command(22, 0, 0, 0, 0, 0, 0, alt).result == ACCEPTED
    c.wait_type("GLOBAL_POSITION_INT", 8.0, lambda m: m.relative_alt > alt * 1000 - 100)
    return mode


def test_arducopter_loiter_without_rc_descends_and_brake_holds(serve):
    cfg = config("ardupilot", ardupilot=dict(rc_throttle=0.0, pilot_speed_dn_cm_s=150.0))
    srv, c = serve(cfg, speed=5.0)
    mode = _arducopter_takeoff(c)
    assert c.command(176, mode, 5).result == ACCEPTED  # LOITER
    gp = c.wait_type("GLOBAL_POSITION_INT", 3.0, lambda m: m.vz > 140)  # NED cm/s: descending
    assert gp.vz < 165 and c.last["HEARTBEAT"].custom_mode == 5  # PILOT_SPEED_DN, still LOITER
    assert c.command(176, mode, 17).result == ACCEPTED  # BRAKE: stops and holds
    c.wait_type("HEARTBEAT", 2.0, lambda m: m.custom_mode == 17)
    _pump_for(c, 1.0)  # 5 s simulated
    z0 = c.last["GLOBAL_POSITION_INT"].relative_alt
    _pump_for(c, 0.6)
    gp = c.last["GLOBAL_POSITION_INT"]
    assert abs(gp.relative_alt - z0) < 60 and abs(gp.vz) < 10 and gp.relative_alt > 1000


def test_px4_local_origin_above_the_takeoff_point_over_udp(serve):
    srv, c = serve(config("px4", estimator=dict(origin_height_m=1.5)), lockstep=True)
    c.step(rates(thrust=0.0), 3)
    assert c.pos[2] == pytest.approx(1.5, abs=1e-3)  # on the ground, below the origin
    assert c.command(512, mavlink.MAVLINK_MSG_ID_HOME_POSITION).result == ACCEPTED
    home = c.wait_type("HOME_POSITION", 2.0)
    assert home.z == pytest.approx(1.5) and home.altitude == round(srv.cfg.home.alt_m * 1000)
    assert c.last["GLOBAL_POSITION_INT"].relative_alt == 0
