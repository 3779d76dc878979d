"""Helpers for the MAVLink flight tests (test_fly_*.py, test_demo.py): the bundled vehicle in a
thread or a child process on free loopback ports, flight configs, and the offline reference
run under the same conditions. No tests here."""
from __future__ import annotations

import contextlib
import dataclasses
import os
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import controllers
from quadlink.companion.flyconfig import SECTIONS, LawConfig, LinkConfig, LogConfig, overlay
from quadlink.companion.missionconfig import MissionConfig
from quadlink.companion.offboard import FlyConfig
from quadlink.offline.scenarios import load_scenario

REPO = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def sim_config_file(tmp_path: Path, **failsafe) -> Path:
    """configs/sim.toml with some [failsafe] values replaced (keys as in the file)."""
    text = (REPO / "configs" / "sim.toml").read_text()
    for key, value in failsafe.items():
        text, n = re.subn(rf"(?m)^{key}\s*=\s*[^#\n]*", f"{key} = {value} ", text)
        assert n == 1, key
    path = tmp_path / "sim.toml"
    path.write_text(text.replace('vehicle_file = "vehicle.toml"',
                                 f'vehicle_file = "{REPO / "configs" / "vehicle.toml"}"'))
    return path


@contextlib.contextmanager
def vehicle_thread(scenario: str | None = "nominal", *, lockstep: bool = True, config=None):
    """The bundled vehicle in this process (it can be inspected: server.vehicle.ap ...)."""
    from quadlink.cli.sim import make_server
    dead = free_udp_port()
    server = make_server(str(config) if config else None, scenario, lockstep=lockstep,
                         api_bind_port=0, gcs_bind_port=0, api_remote_port=dead, gcs_remote_port=dead)
    server.start()
    try:
        yield server
    finally:
        server.stop()


@contextlib.contextmanager
def vehicle_process(scenario: str | None = "nominal", *, lockstep: bool = True, config=None):
    """`python -m quadlink.cli.sim` as a child process; yields (Popen, api_port)."""
    dead = free_udp_port()
    cmd = [sys.executable, "-m", "quadlink.cli.sim", "--api-port", "0", "--gcs-port", "0",
           "--api-remote-port", str(dead), "--gcs-remote-port", str(dead), "--quiet"]
    if lockstep:
        cmd.append("--lockstep")
    if scenario:
        cmd += ["--scenario", scenario]
    if config:
        cmd += ["--config", str(config)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=ENV, cwd=REPO)
    try:
        line = proc.stdout.readline()
        m = re.search(r"ready api=(\d+)", line)
        assert m, f"vehicle did not start: {line!r} {proc.stderr.read() if proc.poll() is not None else ''}"
        proc.ready_line = line  # the other ports: "... gcs=PORT ..."
        yield proc, int(m.group(1))
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        proc.stdout.close()
        proc.stderr.close()


def fly_config(port: int, log_dir: Path, *, controller="absmc-ext", scenario="nominal",
               setpoint="rates", rate_hz=100.0, duration_s=20.0, **kw) -> FlyConfig:
    """The tests' flight: `kw` sets FlyConfig's fields, a section given as a dict
    (`mission=dict(hold_s=2.0)`) replaces only the values it names (flyconfig.overlay)."""
    scn = load_scenario(scenario)
    sections = {k: kw.pop(k) for k in list(kw) if k in SECTIONS and isinstance(kw[k], dict)}
    base = dict(trajectory=scn.trajectory, trajectory_name=scn.name, model=scn.model, scenario=scn,
                link=LinkConfig(url=f"udpout:127.0.0.1:{port}", connect_timeout_s=5.0),
                law=LawConfig(controller=controller),
                mission=MissionConfig(setpoint=setpoint, rate_hz=rate_hz, duration_s=duration_s,
                                      takeoff_alt_m=1.5, hold_s=0.5),
                steady_from_s=min(scn.timing.steady_from_s, duration_s / 2),
                log=LogConfig(dir=log_dir), handle_signals=False,
                controller_obj=controllers.make_controller(controller, scn.model))
    base.update(kw)
    return overlay(FlyConfig(**base), sections)


def offline_reference(controller: str, scenario: str, *, rate_hz: float, duration_s: float,
                      disturbance_t0_s: float = 0.0) -> dict:
    """quadlink.offline.simulate at the flight's control rate, optionally with the disturbance clock
    shifted to where the vehicle's was when offboard began (the vehicle's disturbance runs on
    its own simulated time, which includes takeoff)."""
    from quadlink.offline.simulate import simulate
    scn = load_scenario(scenario)
    timing = dataclasses.replace(scn.timing, duration_s=duration_s,
                                 steady_from_s=min(scn.timing.steady_from_s, duration_s / 2))
    scn = dataclasses.replace(scn, timing=timing)
    return simulate(controller, scn, controller=controllers.make_controller(controller, scn.model),
                    control_rate_hz=rate_hz, disturbance_t0_s=disturbance_t0_s).metrics


def wait_for(pred, timeout_s: float, what: str, poll_s: float = 0.02):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if pred():
            return time.monotonic() - t0
        time.sleep(poll_s)
    raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")


STATE_COLUMNS = ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "phi_dot", "theta_dot", "psi_dot")


def offline_matched(controller: str, scenario: str, log: dict, *, rate_hz: float, duration_s: float) -> dict:
    """quadlink.offline.simulate started where the MAVLink flight started: from the vehicle's state when
    offboard began (hovering at the anchor, not at rest on the ground), against the same
    anchored reference, with the disturbance clock where the vehicle's was. For the adaptive
    controllers the ground start's large initial transient leaves different adaptive gains at
    t = 10 s, which changes the steady error by 20-50 %, so this is the like-for-like reference
    for a torque flight."""
    from quadlink.offline.simulate import simulate
    from quadlink.base.trajectories import anchored

    scn = load_scenario(scenario)
    timing = dataclasses.replace(scn.timing, duration_s=duration_s,
                                 steady_from_s=min(scn.timing.steady_from_s, duration_s / 2))
    scn = dataclasses.replace(scn, timing=timing)
    x0 = tuple(float(log[k][0]) for k in STATE_COLUMNS)
    ref0 = (float(log["x_ref"][0]), float(log["y_ref"][0]), float(log["z_ref"][0]))
    traj = anchored(scn.trajectory, ref0, float(log["yaw_ref"][0]))
    return simulate(controller, scn, controller=controllers.make_controller(controller, scn.model),
                    control_rate_hz=rate_hz, x0=x0, trajectory=traj,
                    disturbance_t0_s=float(log["t_vehicle_s"][0])).metrics


def assert_estimates_in_bounds(res, ctrl):
    """Every logged adaptive estimate inside its projection bounds (absmc / absmc-ext)."""
    g = ctrl.gains
    cmax = g.c1_max_pos_m_s2 + g.c1_max_att_rad_s2
    log = res.log
    for k, axis in enumerate(("x", "y", "z", "phi", "theta", "psi")):
        c1 = log[f"c1_{axis}"]
        assert all(0.0 <= v <= cmax[k] + 1e-9 for v in c1), (axis, min(c1), max(c1), cmax[k])
        if hasattr(g, "rho_max_pos_1_s"):
            lo, hi = ((g.rho_min_pos_1_s, g.rho_max_pos_1_s) if k < 3 else (g.rho_min_att_1_rad, g.rho_max_att_1_rad))
            rho = log[f"rho_{axis}"]
            assert all(lo - 1e-9 <= v <= hi + 1e-9 for v in rho), (axis, min(rho), max(rho), lo, hi)
