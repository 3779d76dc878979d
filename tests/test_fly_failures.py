"""Failure paths of `quadlink fly`, end to end on loopback UDP: no vehicle, the vehicle killed
mid-flight, the companion killed mid-flight (the vehicle's own failsafe must hold and land it),
Ctrl-C to a real `quadlink fly` process, and offboard refused by the autopilot."""
from __future__ import annotations

import re
import shutil
import signal
import subprocess
import sys
import threading
import time

import pytest

from quadlink.companion.mission import Outcome
from quadlink.companion.offboard import fly
from quadlink.mavlink.link import ConnectError, connect

from test_fly_support import (ENV, fly_config, free_udp_port, sim_config_file, vehicle_process,
                              vehicle_thread, wait_for)


def quadlink_cmd() -> list[str]:
    """`quadlink` as installed (the console script), else `python -m quadlink`."""
    exe = shutil.which("quadlink")
    return [exe] if exe else [sys.executable, "-m", "quadlink"]


def start_fly(*args, cwd) -> subprocess.Popen:
    return subprocess.Popen(quadlink_cmd() + ["fly", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=ENV, cwd=cwd)


def read_until(stream, pattern: str, timeout_s: float, seen: list) -> str:
    """Read lines (in a helper thread, so the timeout holds) until one matches."""
    found = threading.Event()
    out = {}

    def reader():
        for line in stream:
            seen.append(line)
            if re.search(pattern, line):
                out["line"] = line
                found.set()
                return
        found.set()

    threading.Thread(target=reader, daemon=True).start()
    assert found.wait(timeout_s) and "line" in out, f"no line matching {pattern!r}:\n{''.join(seen)}"
    return out["line"]


# --------------------------------------------------------------------------- no vehicle

@pytest.mark.parametrize("kind", ["udpin", "udpout"])
def test_no_vehicle_is_a_clear_connect_error_in_bounded_time(kind, tmp_path):
    port = free_udp_port()
    t0 = time.monotonic()
    r = subprocess.run(quadlink_cmd() + ["fly", "--connect", f"{kind}:127.0.0.1:{port}",
                                         "--connect-timeout", "1", "--log", str(tmp_path / "log")],
                       capture_output=True, text=True, env=ENV, cwd=tmp_path, timeout=60)
    assert r.returncode == 3, r.stderr
    want = "nothing is sending" if kind == "udpin" else "nothing listening at"
    assert "cannot connect" in r.stderr and want in r.stderr, r.stderr
    assert time.monotonic() - t0 < 20  # 1 s timeout + interpreter start-up
    assert not (tmp_path / "log").exists()  # the flight never started: no log folder
    assert "log:" not in r.stdout


def test_a_refused_udpout_port_fails_at_once_naming_the_endpoint_and_the_fix():
    port = free_udp_port()  # nothing listens there: the kernel answers ICMP port unreachable
    t0 = time.monotonic()
    with pytest.raises(ConnectError) as e:
        connect(f"udpout:127.0.0.1:{port}", timeout_s=5.0)
    waited = time.monotonic() - t0
    assert waited < 1.0, waited  # not the 5 s timeout
    text = str(e.value)
    assert f"udpout:127.0.0.1:{port}" in text and "ICMP port unreachable" in text, text
    assert "start the autopilot first" in text and "14580" in text, text


def test_a_failed_connect_in_the_default_log_place_leaves_no_folder(tmp_path):
    r = subprocess.run(quadlink_cmd() + ["fly", "--connect", f"udpout:127.0.0.1:{free_udp_port()}"],
                       capture_output=True, text=True, env=ENV, cwd=tmp_path, timeout=60)
    assert r.returncode == 3 and "nothing listening at" in r.stderr, r.stderr
    assert list(tmp_path.iterdir()) == []  # no quadlink-logs/fly-<time>/ with an empty flight.csv


# --------------------------------------------------------------------------- vehicle killed

@pytest.mark.slow
def test_vehicle_killed_mid_flight_is_detected_within_the_loss_timeout(tmp_path):
    with vehicle_process("nominal", lockstep=True) as (proc, port):
        killed = {}

        def notice(text, level):
            if text.startswith("offboard: flying") and not killed:
                def kill():
                    time.sleep(0.3)
                    proc.send_signal(signal.SIGKILL)
                    killed["t"] = time.monotonic()
                threading.Thread(target=kill, daemon=True).start()

        cfg = fly_config(port, tmp_path, duration_s=30.0, notice=notice)
        res = fly(cfg)
        detected = time.monotonic()
    assert res.outcome is Outcome.LINK_LOST and res.exit_code == 4, res.events
    assert "t" in killed, res.events
    assert "no telemetry from the vehicle for" in res.reason and "offboard-loss timeout 1 s" in res.reason
    assert detected - killed["t"] <= 1.0 + 0.3  # COM_OF_LOSS_T = 1 s, plus a wait slice
    assert len(res.log["t"]) > 10  # what was flown is logged and its metrics computed
    assert res.metrics is not None and (tmp_path / "flight.csv").exists()


# --------------------------------------------------------------------------- companion killed

@pytest.mark.slow
def test_companion_killed_mid_flight_leaves_the_vehicle_to_its_failsafe(tmp_path):
    conf = sim_config_file(tmp_path, offboard_loss_land_delay_s=1.0)  # QL_OF_LAND_T
    with vehicle_thread("nominal", lockstep=True, config=conf) as server:
        ap = server.vehicle.ap
        p = start_fly("--connect", f"udpout:127.0.0.1:{server.ports['api']}", "--scenario", "nominal",
                      "--takeoff-alt", "1.5", "--log", str(tmp_path / "log"), cwd=tmp_path)
        seen = []
        try:
            read_until(p.stderr, r"offboard: flying", 60, seen)
            time.sleep(0.3)
            assert ap.mode.value == "OFFBOARD" and ap.armed
            p.send_signal(signal.SIGKILL)
            p.wait(10)
        finally:
            if p.poll() is None:
                p.kill()
            p.stdout.close()
            p.stderr.close()
        # lockstep falls back to real time after 1 s without setpoints, COM_OF_LOSS_T = 1 s
        wait_for(lambda: ap.failsafe and ap.mode.value == "AUTO.LOITER", 6.0, "the offboard-loss failsafe (Hold)")
        wait_for(lambda: ap.mode.value == "AUTO.LAND", 4.0, "the failsafe landing")
        wait_for(lambda: server.vehicle.state.landed and not ap.armed, 20.0, "landed and disarmed")
        assert server.vehicle.state.crash_reason is None


# --------------------------------------------------------------------------- Ctrl-C

@pytest.mark.slow
def test_ctrl_c_lands_and_the_exit_status_says_so(tmp_path):
    with vehicle_thread("nominal", lockstep=True) as server:
        ap = server.vehicle.ap
        p = start_fly("--connect", f"udpout:127.0.0.1:{server.ports['api']}", "--scenario", "nominal",
                      "--takeoff-alt", "1.5", "--log", str(tmp_path / "log"), cwd=tmp_path)
        seen = []
        try:
            read_until(p.stderr, r"offboard: flying", 60, seen)
            time.sleep(0.3)
            p.send_signal(signal.SIGINT)
            out, err = p.communicate(timeout=60)
        finally:
            if p.poll() is None:
                p.kill()
                p.communicate()
        err = "".join(seen) + err
        assert p.returncode == 130, err
        assert "Ctrl-C: handing the vehicle to hold and landing" in err
        assert "interrupted" in out and "exit 130" in out, out
        assert server.vehicle.state.landed and not ap.armed and server.vehicle.state.crash_reason is None
        # it really went through hold before landing
        assert re.search(r"tracking -> hold-request.*\n.*hold-request -> holding", err), err


# --------------------------------------------------------------------------- offboard refused

def test_offboard_refused_shows_the_autopilots_reason(tmp_path):
    # A vehicle that wants a setpoint less than 1 ms old when asked for offboard: in lockstep
    # the newest is one step (10 ms) old, so it refuses, and says why.
    conf = sim_config_file(tmp_path, offboard_entry_fresh_s=0.001)
    with vehicle_thread("nominal", lockstep=True, config=conf) as server:
        res = fly(fly_config(server.ports["api"], tmp_path / "log", duration_s=5.0))
        assert not server.vehicle.ap.armed and server.vehicle.state.landed
    assert res.outcome is Outcome.REFUSED and res.exit_code == 5
    assert "offboard refused" in res.reason and "TEMPORARILY_REJECTED" in res.reason
    assert "no setpoints (stream one at > 2 Hz first)" in res.reason
