"""The whole mission against a real autopilot SITL: preflight (from a cold boot), arm, take
off, offboard, the helix, hold, land, disarm, as `quadlink fly` in its own process.

Each SITL is named by an environment variable holding a command that starts it in the
foreground (it is stopped with SIGTERM to its process group afterwards), and the URL the
companion connects to:

    QUADLINK_ARDUCOPTER_SITL   e.g. /path/to/start_arducopter.sh    QUADLINK_ARDUCOPTER_URL (tcp:127.0.0.1:5760)
    QUADLINK_PX4_SITL          e.g. /path/to/start_px4.sh           QUADLINK_PX4_URL (udpin:127.0.0.1:14540)

QUADLINK_SITL_CONTROLLERS (comma-separated, default absmc-ext) names the controllers flown,
one whole mission each from a cold boot, with what the companion is told about each
autopilot's loop: its profile in configs/profiles, written by `quadlink identify` against that
SITL (the hand-found options of docs/autopilots.md's rounds are retired).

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
            ["--profile", "px4-sih"]),
}
# Each flies the profile `quadlink identify` wrote (configs/profiles/NAME.toml: the rate loop,
# hover thrust, drag, the estimate's options and the laws' gains), for every law alike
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


def fly_argv(name: str, controller: str, url: str, log_dir) -> list[str]:
    """`quadlink fly`'s arguments for one whole mission against SITL `name`."""
    extra = SITLS[name][3]
    return ["fly", "--connect", url, "--trajectory", "helix", "--controller", controller,
            "--duration", "20", "--takeoff-alt", "2.0", "--hold", "3", "--connect-timeout", "60",
            "--preflight-timeout", "150", "--log", str(log_dir), "--json", *extra,
            *PER_CONTROLLER.get((name, controller), [])]


@pytest.mark.parametrize("name", sorted(SITLS))
def test_the_sitl_missions_fly_their_profiles(name, tmp_path):
    """Without a SITL: each mission's command line builds (no retired option in it) and flies
    with everything its profile holds (the profile's loop values, its autopilot)."""
    import argparse
    from quadlink.cli import fly
    from quadlink.ident.profile import load_profile
    p = argparse.ArgumentParser()
    fly.add_parser(p.add_subparsers())
    cfg = fly.build_config(p.parse_args(fly_argv(name, "absmc-ext", SITLS[name][2], tmp_path / "log")))
    extra = SITLS[name][3]
    prof = load_profile(extra[extra.index("--profile") + 1])
    assert cfg.profile_autopilot == prof.provenance.autopilot
    assert cfg.predict.extra_s == prof.loop.rate_loop_delay_s and cfg.predict.rate_tau_s == prof.loop.rate_loop_tau_s
    assert cfg.compensation.hover_thrust == prof.loop.hover_thrust
    assert cfg.compensation.velocity_from_position_s == prof.loop.velocity_from_position_s
    assert cfg.model.rotor_limits == prof.loop.rotor_limits


@pytest.mark.sitl
@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("name", sorted(SITLS))
def test_whole_mission_against_sitl(name, controller, tmp_path):
    var, url_var, url_default, _ = SITLS[name]
    command = os.environ.get(var)
    if not command:
        pytest.skip(f"no {name} SITL named: set {var} to a command that starts one "
                    f"(and {url_var}, default {url_default}); docs/autopilots.md")
    url = os.environ.get(url_var, url_default)
    sitl = start_sitl(command, tmp_path / "sitl.log")
    log_dir = tmp_path / "log"
    try:
        cmd = [sys.executable, "-m", "quadlink", *fly_argv(name, controller, url, log_dir)]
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
