"""The whole mission against a real autopilot SITL: preflight (from a cold boot), arm, take
off, offboard, the helix, hold, land, disarm, as `quadlink fly` in its own process.

Each SITL is named by an environment variable holding a command that starts it in the
foreground (it is stopped with SIGTERM to its process group afterwards), and the URL the
companion connects to:

    QUADLINK_ARDUCOPTER_SITL   e.g. /path/to/start_arducopter.sh    QUADLINK_ARDUCOPTER_URL (tcp:127.0.0.1:5760)
    QUADLINK_PX4_SITL          e.g. /path/to/start_px4.sh           QUADLINK_PX4_URL (udpin:127.0.0.1:14540)

QUADLINK_SITL_CONTROLLERS (comma-separated, default absmc-ext) names the controllers flown,
one whole mission each from a cold boot, with what the companion is told about each
autopilot's loop (the options in SITLS: ArduCopter's identified profile; PX4's options as
measured in docs/autopilots.md).

Without the variable the test is skipped and says so. What is asserted, from the autopilot's
own telemetry: exit 0 (completed, the autopilot's own disarm), the hold within 0.3 m of
height and 0.5 m of position, touchdown at no more than 1 m/s (docs/autopilots.md).
"""
from __future__ import annotations

import json
import os
import shlex
import signal
import subprocess
import sys

import pytest

from flight_tlog import hold_and_touchdown
from test_fly_support import ENV, REPO

SITLS = {
    "arducopter": ("QUADLINK_ARDUCOPTER_SITL", "QUADLINK_ARDUCOPTER_URL", "tcp:127.0.0.1:5760",
                   ["--allow-param-write", "--profile", "arducopter-sitl"]),
    "px4": ("QUADLINK_PX4_SITL", "QUADLINK_PX4_URL", "udpin:127.0.0.1:14540",
            ["--learn-hover", "--rate-loop-delay", "0.06", "--rate-loop-tau", "0.05",
             "--velocity-from-position", "0.5", "--vehicle", "px4-sih", "--gains", "px4-sih",
             "--no-rotor-limits", "--track-integral", "1"]),
}
# ArduCopter flies the profile `quadlink identify` wrote (configs/profiles/arducopter-sitl.toml:
# the rate loop, hover thrust, drag and velocity blend), for every law alike
PER_CONTROLLER: dict = {}
CONTROLLERS = [c.strip() for c in os.environ.get("QUADLINK_SITL_CONTROLLERS", "absmc-ext").split(",") if c.strip()]
HOLD_ALT_M, HOLD_POS_M, TOUCHDOWN_M_S = 0.3, 0.5, 1.0
FLIGHT_TIMEOUT_S = 400.0


def start_sitl(command: str, log_path):
    log = open(log_path, "w")
    # its own session: stopping it stops whatever it started, and nothing else
    proc = subprocess.Popen(shlex.split(command), stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)
    proc.log = log
    return proc


def stop_sitl(proc) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    proc.log.close()


@pytest.mark.sitl
@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("name", sorted(SITLS))
def test_whole_mission_against_sitl(name, controller, tmp_path):
    var, url_var, url_default, extra = SITLS[name]
    command = os.environ.get(var)
    if not command:
        pytest.skip(f"no {name} SITL named: set {var} to a command that starts one "
                    f"(and {url_var}, default {url_default}); docs/autopilots.md")
    url = os.environ.get(url_var, url_default)
    sitl = start_sitl(command, tmp_path / "sitl.log")
    log_dir = tmp_path / "log"
    try:
        cmd = [sys.executable, "-m", "quadlink", "fly", "--connect", url, "--trajectory", "helix",
               "--controller", controller,
               "--duration", "20", "--takeoff-alt", "2.0", "--hold", "3", "--connect-timeout", "60",
               "--preflight-timeout", "150", "--log", str(log_dir), "--json", *extra,
               *PER_CONTROLLER.get((name, controller), [])]
        run = subprocess.run(cmd, capture_output=True, text=True, env=ENV, cwd=REPO, timeout=FLIGHT_TIMEOUT_S)
    finally:
        stop_sitl(sitl)
    events = (log_dir / "events.log").read_text() if (log_dir / "events.log").exists() else ""
    assert run.returncode == 0, (run.stdout[-2000:], run.stderr[-3000:], events[-3000:])
    metrics = json.loads(run.stdout.strip().splitlines()[-1])
    flight = metrics["flight"]
    assert flight["outcome"] == "completed" and "-> done (disarmed)" in events
    import numpy as np
    t_vehicle = np.genfromtxt(log_dir / "flight.csv", delimiter=",", names=True)["t_vehicle_s"]
    tl = hold_and_touchdown(log_dir / "flight.tlog", float(t_vehicle[-1]))
    loop = flight["loop"]
    print(f"\n{name} SITL {controller} ({flight['autopilot']['profile']} {flight['autopilot']['version']}): "
          f"hold height error {tl['hold_alt_err_m']:.3f} m, position {tl['hold_pos_err_m']:.3f} m; "
          f"touchdown {tl['touchdown_m_s']:.2f} m/s; steady RMS {1e3 * metrics['steady_rms_error_m']:.1f} mm; "
          f"hover thrust {loop['hover_thrust']:.4f} (autopilot {loop['hover_thrust_autopilot']})")
    assert tl["held"], tl  # slowed to a hold at all before the landing (else 0 m says nothing)
    assert tl["hold_alt_err_m"] <= HOLD_ALT_M, tl
    assert tl["hold_pos_err_m"] <= HOLD_POS_M, tl
    assert tl["touchdown_m_s"] <= TOUCHDOWN_M_S, tl
