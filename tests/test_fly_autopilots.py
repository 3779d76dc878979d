"""Integration: `quadlink fly` against the bundled vehicle as PX4 and as ArduCopter, over real
sockets on 127.0.0.1 (free ports per test), in lockstep.

- The same flight on both: connect, arm, take off, enter the offboard mode (PX4 OFFBOARD,
  ArduPilot GUIDED), fly the `nominal` helix with absmc-ext at 100 Hz rate setpoints, hold,
  land, disarm. ArduPilot starts with GUID_OPTIONS = 0 and the companion, allowed to, sets bit 3
  and reads it back (and restores it after). Both steady RMS are printed (-s) and must agree within 20 %.
- Refusals: ArduCopter reading thrust as a climb rate (the CLI stops, exit 2, with the exact
  message), arming refused (the autopilot's own text in the companion's reason, both
  autopilots), and a pilot's LOITER mid-flight (ArduCopter then rejects the rate setpoints with
  a STATUSTEXT reason; the companion reports a takeover) with the companion on the TCP link.
"""
from __future__ import annotations

import socket
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from quadlink.cli.sim import make_server
from quadlink.companion.mission import Outcome
from quadlink.companion.offboard import fly

from test_fly_support import fly_config, free_udp_port, sim_config_file

EXACT = ("ArduPilot treats SET_ATTITUDE_TARGET thrust as a climb rate: set GUID_OPTIONS bit 3 "
         "(value 8), e.g. param set GUID_OPTIONS 8, or rerun with --allow-param-write")
DURATION_S = 20.0  # steady window t in [10, 20] s


def start_vehicle(autopilot: str, config=None, scenario="nominal", before_start=None):
    """The bundled vehicle in a thread on free ports; returns (server, UDP port to speak to).
    `before_start(server)` runs on the vehicle before its links serve (no network)."""
    dead = free_udp_port()
    if autopilot == "ardupilot":
        srv = make_server(str(config) if config else None, scenario, autopilot="ardupilot",
                          lockstep=True, tcp_port=0, udp_bind_port=0, udp_remote_port=dead)
        port = srv.ports["gcs"]  # ArduPilot SITL's UDP link (the "gcs" one of the two)
    else:
        srv = make_server(str(config) if config else None, scenario, lockstep=True, api_bind_port=0,
                          gcs_bind_port=0, api_remote_port=dead, gcs_remote_port=dead)
        port = srv.ports["api"]
    if before_start is not None:
        before_start(srv)
    srv.start()
    return srv, port


def test_nominal_helix_flies_alike_on_px4_and_ardupilot(tmp_path):
    results = {}
    for autopilot in ("px4", "ardupilot"):
        srv, port = start_vehicle(autopilot)
        try:
            assert srv.vehicle.ap.params.get("GUID_OPTIONS", 0.0) == 0.0
            t0 = time.perf_counter()
            res = fly(fly_config(port, tmp_path / autopilot, controller="absmc-ext", scenario="nominal",
                                 setpoint="rates", rate_hz=100.0, duration_s=DURATION_S, mission=dict(allow_param_write=True)))
            wall = time.perf_counter() - t0
            ap = srv.vehicle.ap
            assert res.outcome is Outcome.COMPLETED, (autopilot, res.reason, res.events[-8:])
            assert res.lockstep and res.metrics["flight"]["loop"]["lockstep_resends"] == 0
            assert not ap.armed and srv.vehicle.state.landed and srv.vehicle.physics.crash is None
            assert ap.stats.setpoints_accepted >= DURATION_S * 100
            texts = " | ".join(t for _, _, t in res.events)
            if autopilot == "ardupilot":
                assert ap.params["GUID_OPTIONS"] == 0.0 and ap.mode_name == "LAND"  # put back
                assert "GUID_OPTIONS set to 8 (was 0) and read back" in texts
                assert "GUID_OPTIONS restored to 0" in texts
                assert "profile ArduPilot" in texts and "MOT_THST_HOVER, from autopilot" in texts
                assert "GUID_TIMEOUT, from autopilot" in texts
            else:
                assert "profile PX4" in texts and "MPC_THR_HOVER, from autopilot" in texts
            results[autopilot] = (res.metrics["steady_rms_error_m"], wall,
                                  res.metrics["flight"]["loop"]["realtime_factor"])
        finally:
            srv.stop()
    print("\nnominal helix, absmc-ext, 100 Hz rate setpoints over UDP, lockstep: steady RMS "
          "t in [10, 20] s")
    for autopilot, (rms, wall, rtf) in results.items():
        print(f"  {autopilot:<9} {1e3 * rms:9.5f} mm   (flight {wall:4.1f} s wall, tracking at {rtf:.1f}x real time)")
    px4, ap = results["px4"][0], results["ardupilot"][0]
    # the same laws through either personality: 0.36770 vs 0.36811 mm (0.11 %) in two runs
    assert abs(ap - px4) <= 5e-3 * px4, (px4, ap)


def test_cli_stops_before_arming_when_arducopter_reads_thrust_as_a_climb_rate(tmp_path, capsys):
    from quadlink.cli.main import main
    srv, port = start_vehicle("ardupilot")
    try:
        rc = main(["fly", "--connect", f"udpout:127.0.0.1:{port}", "--scenario", "nominal",
                   "--duration", "2", "--log", str(tmp_path / "log"), "--quiet"])
        out, err = capsys.readouterr()
        assert rc == 2, (out, err)
        assert f"outcome: not_configured (exit 2): {EXACT}" in out, out
        ap = srv.vehicle.ap
        assert not ap.armed and ap.mode_name == "STABILIZE" and ap.params["GUID_OPTIONS"] == 0.0
        assert ap.stats.setpoints_accepted == 0  # nothing was ever flown on the climb-rate meaning
    finally:
        srv.stop()


@pytest.mark.parametrize("autopilot, reason", [
    ("px4", "MAV_CMD_COMPONENT_ARM_DISARM TEMPORARILY_REJECTED: Arming denied: battery low (0 %)"),
    ("ardupilot", "MAV_CMD_COMPONENT_ARM_DISARM FAILED: PreArm: Battery 1 below minimum arming capacity (0 %)"),
])
def test_arming_refused_surfaces_the_autopilots_reason(autopilot, reason, tmp_path):
    config = sim_config_file(tmp_path, capacity_mah=0.1)  # emptied by 4 s of idle current
    srv, port = start_vehicle(autopilot, config, before_start=lambda s: s.vehicle.advance(4000))
    try:
        res = fly(fly_config(port, tmp_path / "log", duration_s=2.0,
                             mission=dict(allow_param_write=True, preflight_timeout_s=8.0)))  # refused, asked again after 5 s, given up
        assert res.outcome is Outcome.REFUSED and res.exit_code == 5, res.reason
        assert res.reason == f"arming refused: {reason}"
        assert not srv.vehicle.ap.armed and res.metrics is None
    finally:
        srv.stop()


def test_loiter_mid_flight_rejects_rate_setpoints_with_a_reason_and_is_a_takeover(tmp_path):
    """The companion on ArduPilot SITL's TCP link; a 'pilot' on the UDP link switches to LOITER
    five seconds into the trajectory."""
    srv, udp_port = start_vehicle("ardupilot")
    pilot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    pilot.bind(("127.0.0.1", 0))
    codec = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    ap = srv.vehicle.ap
    done = threading.Event()

    def switch_to_loiter():
        while not done.is_set():
            if ap.mode_name == "GUIDED" and ap.stats.setpoints_accepted > 500:
                pilot.sendto(mavlink2.MAVLink_command_long_message(
                    1, 1, mavlink2.MAV_CMD_DO_SET_MODE, 0, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                    5, 0, 0, 0, 0, 0).pack(codec), ("127.0.0.1", udp_port))
                return
            time.sleep(0.005)

    gcs = threading.Thread(target=switch_to_loiter, daemon=True)
    gcs.start()
    try:
        res = fly(fly_config(0, tmp_path / "log",
                             duration_s=15.0, link=dict(url=f"tcp:127.0.0.1:{srv.ports['api']}"),
                             mission=dict(allow_param_write=True)))
        assert res.outcome is Outcome.TOOK_OVER and res.exit_code == 6, res.reason
        assert "(now LOITER)" in res.reason, res.reason
        assert "SET_ATTITUDE_TARGET ignored in LOITER: ArduCopter accepts it in GUIDED and " \
               "GUIDED_NOGPS only" in res.reason, res.reason
        assert ap.mode_name == "LOITER" and ap.armed and ap.stats.setpoints_rejected > 0
        assert srv.links["api"].connections == 1 and srv.vehicle.physics.crash is None
    finally:
        done.set()
        gcs.join(2.0)
        pilot.close()
        srv.stop()
