"""`quadlink fly` as a command: --json prints the same object as `simulate --json` (plus the
flight's own record), --plot writes the figures, `quadlink plot` redraws them from the log,
and a serial URL works (over a pseudo-terminal)."""
from __future__ import annotations

import json
import os
import subprocess
import threading
import time

from pymavlink.dialects.v20 import common as mavlink2

from quadlink.mavlink.link import connect

from test_fly_failures import quadlink_cmd
from test_fly_support import ENV, vehicle_thread


def test_fly_json_and_plot_then_quadlink_plot(tmp_path):
    with vehicle_thread("nominal", lockstep=True) as server:
        r = subprocess.run(quadlink_cmd() + ["fly", "--connect", f"udpout:127.0.0.1:{server.ports['api']}",
                                             "--scenario", "nominal", "--duration", "4", "--takeoff-alt", "1.5",
                                             "--json", "--plot", "--log", "log"],
                           capture_output=True, text=True, env=ENV, cwd=tmp_path, timeout=120)
    assert r.returncode == 0, r.stderr
    fly = json.loads(r.stdout)
    sim = subprocess.run(quadlink_cmd() + ["simulate", "--scenario", "nominal", "--duration", "2", "--json"],
                         capture_output=True, text=True, env=ENV, cwd=tmp_path, timeout=120)
    assert sim.returncode == 0, sim.stderr
    assert set(json.loads(sim.stdout)) <= set(fly)
    assert fly["controller"] == "absmc-ext" and fly["scenario"] == "nominal"
    assert fly["flight"]["outcome"] == "completed" and fly["flight"]["loop"]["lockstep"]
    figs = tmp_path / "log" / "figures"
    assert sorted(p.name for p in figs.iterdir()) == ["commands.png", "error.png", "estimates.png", "path_3d.png"]
    r = subprocess.run(quadlink_cmd() + ["plot", "log", "--out", "again"], capture_output=True, text=True,
                       env=ENV, cwd=tmp_path, timeout=120)
    assert r.returncode == 0, r.stderr
    assert len(list((tmp_path / "again").glob("*.png"))) == 4


def test_plot_of_a_directory_without_a_flight_is_a_usage_error(tmp_path):
    r = subprocess.run(quadlink_cmd() + ["plot", str(tmp_path)], capture_output=True, text=True,
                       env=ENV, cwd=tmp_path, timeout=60)
    assert r.returncode == 2 and "no flight.csv" in r.stderr


def test_serial_url_connects_over_a_pseudo_terminal():
    master, slave = os.openpty()
    path = os.ttyname(slave)
    stop = threading.Event()

    def autopilot():
        mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        hb = mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4,
                                                0, 0, mavlink2.MAV_STATE_STANDBY, 3)
        while not stop.is_set():
            os.write(master, hb.pack(mav))
            time.sleep(0.05)

    th = threading.Thread(target=autopilot, daemon=True)
    th.start()
    try:
        link, ident, _ = connect(f"{path},115200", timeout_s=2.0)
        link.close()
    finally:
        stop.set()
        th.join()
        os.close(master)
        os.close(slave)
    assert (ident.sysid, ident.autopilot_name) == (1, "PX4")
