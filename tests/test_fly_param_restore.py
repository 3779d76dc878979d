"""What the companion changes on the autopilot it puts back: ArduPilot's GUID_OPTIONS, set to
8 with --allow-param-write so that thrust is thrust, is written back to its old value and read
back at the end of the flight, completed, aborted or interrupted (Ctrl-C). Against the bundled
vehicle in its ArduPilot personality over real UDP on 127.0.0.1, lockstep."""
from __future__ import annotations

import signal

from quadlink.companion.mission import Outcome
from quadlink.companion.offboard import fly

from test_fly_autopilots import start_vehicle
from test_fly_failures import read_until, start_fly
from test_fly_support import fly_config


def texts(res) -> str:
    return " | ".join(t for _, _, t in res.events)


def test_a_completed_flight_restores_guid_options_and_reads_it_back(tmp_path):
    srv, port = start_vehicle("ardupilot")
    try:
        ap = srv.vehicle.ap
        assert ap.params["GUID_OPTIONS"] == 0.0
        res = fly(fly_config(port, tmp_path, duration_s=2.0, mission=dict(allow_param_write=True)))
        assert res.outcome is Outcome.COMPLETED, res.reason
        assert "GUID_OPTIONS set to 8 (was 0) and read back" in texts(res)
        assert ap.params["GUID_OPTIONS"] == 0.0
        assert "GUID_OPTIONS restored to 0 (this flight had set it to 8) and read back" in texts(res)
        assert res.metrics["flight"]["params_restored"] == [
            {"name": "GUID_OPTIONS", "was": 0.0, "set": 8.0, "restored": True}]
    finally:
        srv.stop()


def test_an_aborted_flight_restores_guid_options_after_landing(tmp_path):
    srv, port = start_vehicle("ardupilot")
    try:
        ap = srv.vehicle.ap
        ap.params["GUID_OPTIONS"] = 1.0  # other bits the pilot had set stay as they were
        res = fly(fly_config(port, tmp_path, duration_s=20.0,
                             mission=dict(allow_param_write=True, max_error_m=0.03)))  # the take-off's transient trips it
        assert res.outcome is Outcome.ABORTED and "diverging" in res.reason, res.reason
        assert not ap.armed
        assert ap.params["GUID_OPTIONS"] == 1.0, texts(res)
    finally:
        srv.stop()


def test_ctrl_c_lands_then_restores_guid_options(tmp_path):
    srv, port = start_vehicle("ardupilot")
    try:
        ap = srv.vehicle.ap
        p = start_fly("--connect", f"udpout:127.0.0.1:{port}", "--scenario", "nominal",
                      "--takeoff-alt", "1.5", "--allow-param-write", "--log", str(tmp_path / "log"),
                      cwd=tmp_path)
        seen = []
        try:
            read_until(p.stderr, r"offboard: flying", 60, seen)
            assert ap.params["GUID_OPTIONS"] == 8.0
            p.send_signal(signal.SIGINT)
            out, err = p.communicate(timeout=60)
        finally:
            if p.poll() is None:
                p.kill()
                p.communicate()
        err = "".join(seen) + err
        assert p.returncode == 130, err
        assert not ap.armed and srv.vehicle.state.landed
        assert ap.params["GUID_OPTIONS"] == 0.0, err
        assert "GUID_OPTIONS restored to 0" in err
    finally:
        srv.stop()


def test_px4s_takeoff_altitude_is_put_back_after_the_flight(tmp_path):
    srv, port = start_vehicle("px4")
    try:
        ap = srv.vehicle.ap
        before = ap.params["MIS_TAKEOFF_ALT"]
        res = fly(fly_config(port, tmp_path, duration_s=2.0))  # takes off to 1.5 m
        assert res.outcome is Outcome.COMPLETED, res.reason
        assert before != 1.5 and ap.params["MIS_TAKEOFF_ALT"] == before, texts(res)
        assert f"MIS_TAKEOFF_ALT restored to {before:g} (this flight had set it to 1.5)" in texts(res)
    finally:
        srv.stop()
