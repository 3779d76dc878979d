"""MAVSDK (the native `mavsdk` 4.x package, which runs MAVSDK's C++ core in-process) flies the
bundled vehicle exactly as it flies PX4 SITL: connect, telemetry, arm, takeoff, offboard with
attitude rates, land. Skipped when mavsdk is not installed (`pip install mavsdk`).

The vehicle runs at --speed 2 (MAVSDK's timeouts are wall-clock; its offboard setpoints come
at 20 Hz wall = 10 Hz simulated, well above PX4's 2 Hz minimum).
"""
import socket
import time

import pytest

mavsdk = pytest.importorskip("mavsdk")
pytestmark = pytest.mark.mavsdk

from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.offboard import AttitudeRate, Offboard  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, Telemetry  # noqa: E402

from quadlink.cli.sim import make_server  # noqa: E402

SPEED = 2.0


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _until(cond, timeout_s, what):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"{what} not within {timeout_s} s")


def _mavsdk_listening(drone) -> int:
    """The port MAVSDK now listens on. A free port found by binding and closing can be taken by
    another test worker before MAVSDK binds it (seen as BIND_ERROR): MAVSDK binds first, on a
    fresh port each try, and the vehicle is pointed at whichever it holds."""
    for _ in range(5):
        port = _free_udp_port()
        result = drone.add_any_connection(f"udpin://127.0.0.1:{port}")
        if result == mavsdk.ConnectionResult.SUCCESS:
            return port
        assert result == mavsdk.ConnectionResult.BIND_ERROR, result
    raise AssertionError("MAVSDK could not bind a free UDP port in 5 tries")


def test_mavsdk_connect_telemetry_arm_takeoff_offboard_rates_land():
    drone = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION))
    port = _mavsdk_listening(drone)
    srv = make_server(speed=SPEED, api_bind_port=0, gcs_bind_port=0, api_remote_port=port,
                      gcs_remote_port=_free_udp_port())
    srv.start()
    texts = []
    try:
        system = drone.first_autopilot(5.0)
        assert system is not None and system.is_connected()
        assert system.autopilot_type() == mavsdk.Autopilot.PX4
        tel, act, off = Telemetry(system), Action(system), Offboard(system)
        tel.subscribe_status_text(lambda st, _: texts.append(st.text))
        _until(lambda: tel.health().is_global_position_ok and tel.health().is_home_position_ok, 5.0, "health")
        assert tel.health().is_armable
        home = srv.cfg.home
        pos = tel.position()
        assert pos.latitude_deg == pytest.approx(home.lat_deg, abs=1e-7)
        assert pos.longitude_deg == pytest.approx(home.lon_deg, abs=1e-7)
        assert pos.absolute_altitude_m == pytest.approx(home.alt_m, abs=0.01)
        assert tel.flight_mode() == FlightMode.HOLD and not tel.armed()

        act.arm()
        _until(tel.armed, 2.0, "armed")
        act.takeoff()
        _until(lambda: tel.in_air() and tel.flight_mode() == FlightMode.HOLD
               and abs(tel.position().relative_altitude_m - 2.5) < 0.15, 8.0, "takeoff to Hold")

        # offboard with attitude rates (MAVSDK: SET_ATTITUDE_TARGET, type_mask 128)
        off.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, srv.vehicle.ap.params["MPC_THR_HOVER"]))
        off.start()
        _until(lambda: tel.flight_mode() == FlightMode.OFFBOARD, 2.0, "OFFBOARD")
        yaw0 = tel.attitude_euler().yaw_deg
        off.set_attitude_rate(AttitudeRate(0.0, 0.0, 30.0, srv.vehicle.ap.params["MPC_THR_HOVER"]))
        time.sleep(1.0 / SPEED)  # 1 s simulated at 30 deg/s
        turned = (tel.attitude_euler().yaw_deg - yaw0) % 360.0
        assert 15.0 < turned < 40.0, turned  # clockwise from above: yaw increases
        alt0 = tel.position().relative_altitude_m
        off.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, srv.vehicle.ap.params["MPC_THR_HOVER"] + 0.05))
        time.sleep(0.5 / SPEED)
        assert tel.position().relative_altitude_m > alt0 + 0.1  # thrust above hover climbs
        off.stop()  # PX4: back to Hold
        _until(lambda: tel.flight_mode() == FlightMode.HOLD, 2.0, "Hold after offboard stop")

        act.land()
        _until(lambda: not tel.in_air(), 15.0 / SPEED + 2.0, "touchdown")
        _until(lambda: not tel.armed(), 3.0 / SPEED + 2.0, "auto-disarm")
        assert any("auto-disarmed" in t for t in texts), texts
        assert srv.vehicle.physics.crash is None
    finally:
        drone.destroy()
        srv.stop()
    assert srv.vehicle.handler_errors == 0, srv.vehicle.last_error
