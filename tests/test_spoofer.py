"""A spoofer on the companion's own port can neither redirect nor fool it.

The companion listens (`udpin`, as on PX4's offboard port 14540) and the bundled vehicle
sends to it. A child process (tests/spoof_vehicle.py) sends 500 frames/s of plausible
vehicle telemetry (system 1, component 1: armed in offboard, a wrong attitude and position,
every command accepted) to the same port from another address. Before, the companion's
replies followed the last sender, so its setpoints went to the spoofer: offboard was
refused ("no setpoints") when the spoofer started before arming, and mid-flight the
vehicle's offboard-loss failsafe fired. Now the link is bound to the vehicle it identified.

Lockstep flights: the spoofer's frames are dropped by address, so they never stall the
step handshake, and the flight is reproducible enough to compare its steady error with the
same flight without the spoofer.
"""
from __future__ import annotations

import contextlib
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from quadlink.companion.mission import Outcome
from quadlink.companion.offboard import Flight
from quadlink.mavlink.signing import load_key

from test_fly_support import ENV, REPO, fly_config, free_udp_port, offline_matched

SPOOFER = Path(__file__).with_name("spoof_vehicle.py")
DURATION_S = 6.0
SCENARIO = "disturbed_unknown_drag"      # a steady error worth comparing (nominal's is ~0.5 mm)


class Spoofer:
    """tests/spoof_vehicle.py as a child process, spawned ready (`spawn`) and set going
    (`go`) on a notice without the interpreter's start-up delay."""

    def __init__(self, port: int, rate: float = 500.0):
        self.port, self.rate = port, rate
        self.proc = None
        self.t_go = self.seconds = None

    def spawn(self) -> "Spoofer":
        self.proc = subprocess.Popen([sys.executable, str(SPOOFER), str(self.port), "--rate", str(self.rate),
                                      "--wait"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, env=ENV, cwd=REPO)
        line = self.proc.stdout.readline()
        assert line.startswith("spoofing from"), (line, self.proc.stderr.read())
        return self

    def go(self) -> None:
        if self.t_go is None:
            self.t_go = time.monotonic()
        if self.proc.stdin is not None:
            self.proc.stdin.write("go\n")
            self.proc.stdin.close()
            self.proc.stdin = None      # communicate() must not flush it

    def stop(self) -> int:
        """Frames sent."""
        self.go()                       # a spoofer never set going sends nothing and exits
        self.seconds = time.monotonic() - self.t_go
        self.proc.terminate()
        out, err = self.proc.communicate(timeout=10)
        m = re.search(r"sent (\d+)", out)
        assert m, (out, err)
        return int(m.group(1))


def vehicle(key_file, companion_port: int, lockstep: bool = True):
    """The bundled vehicle sending to the companion's port: in this process for lockstep,
    a child process in real time (so that it does not share the companion's interpreter)."""
    if not lockstep:
        return vehicle_process(key_file, companion_port)
    from quadlink.cli.sim import make_server
    dead = free_udp_port()
    return make_server(None, SCENARIO, lockstep=True, signing_key_file=key_file and str(key_file),
                       api_bind_port=0, gcs_bind_port=0, api_remote_port=companion_port,
                       gcs_remote_port=dead)


@contextlib.contextmanager
def vehicle_process(key_file, companion_port: int):
    cmd = [sys.executable, "-m", "quadlink.cli.sim", "--api-port", "0", "--gcs-port", "0",
           "--api-remote-port", str(companion_port), "--gcs-remote-port", str(free_udp_port()),
           "--quiet", "--scenario", SCENARIO]
    if key_file:
        cmd += ["--signing-key", str(key_file)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV, cwd=REPO)
    try:
        line = proc.stdout.readline()
        assert "ready api=" in line, (line, proc.stderr.read() if proc.poll() is not None else "")
        proc.links = None
        yield proc
    finally:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()


def flight(tmp_path, name, *, key_file=None, spoof=None, lockstep=True, duration_s=DURATION_S):
    """One flight with the companion on udpin; `spoof` None, "before" (the spoofer runs
    before the companion even starts), "connected" (from when the companion has identified
    the vehicle, before arming) or "mid" (from the start of the trajectory)."""
    port = free_udp_port()
    events = []
    spoofer = Spoofer(port) if spoof else None

    def notice(text, level="info"):
        events.append((level, text))
        if (spoof == "mid" and text.startswith("offboard: flying")
                or spoof == "connected" and text.startswith("autopilot: ")):
            spoofer.go()

    cfg = fly_config(0, tmp_path / name, scenario=SCENARIO, duration_s=duration_s, notice=notice,
                     link=dict(url=f"udpin:127.0.0.1:{port}", signing_key=load_key(key_file) if key_file else None),
                     mission=dict(want_lockstep=lockstep))
    with vehicle(key_file, port, lockstep) as server:
        try:
            if spoofer is not None:
                spoofer.spawn()
            if spoof == "before":
                spoofer.go()
            fl = Flight(cfg)
            res = fl.run()
        finally:
            sent = spoofer.stop() if spoofer is not None and spoofer.proc is not None else 0
        bad_sigs = server.links["api"].stats.bad_signatures if lockstep else None
    # The counters as the flight's JSON carries them (metrics.json, `quadlink fly --json`).
    drops = json.loads((tmp_path / name / "metrics.json").read_text())["flight"]["link"]
    assert drops == {**fl.link.drops(), "bound_to": drops["bound_to"]} == {**res.link, "bound_to": drops["bound_to"]}
    spoof_s = spoofer.seconds if spoofer is not None else 0.0
    return res, drops, (sent, spoof_s), events, bad_sigs


def key(tmp_path):
    path = tmp_path / "key.hex"
    path.write_text(os.urandom(32).hex() + "\n")
    return path


@pytest.fixture(scope="module")
def signed_clean(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("clean")
    kf = key(tmp)
    res, *_ = flight(tmp, "clean", key_file=kf)
    assert res.outcome is Outcome.COMPLETED, res.reason
    return kf, res


def matched_ratio(res, duration_s) -> float:
    """Steady RMS over that of the offline run started from the same state at the same
    disturbance time (test_fly_support.offline_matched). The vehicle's disturbance runs on
    its own clock, and offboard starts at 2.5 or 3.5 s of it (the preflight advances on the
    vehicle's 1 Hz heartbeat), which alone moves the steady error by 7 % (lockstep, 6 s) to
    20 % (real time, 10 s), spoofer or not: the ratio compares like with like."""
    off = offline_matched("absmc-ext", SCENARIO, res.log, rate_hz=100.0, duration_s=duration_s)
    return res.metrics["steady_rms_error_m"] / off["steady_rms_error_m"]


def check_spoofed(res, drops, spoofed, clean, duration_s=DURATION_S):
    sent, spoof_s = spoofed
    assert res.outcome is Outcome.COMPLETED and res.outcome.exit_code == 0, res.reason
    rms, rms0 = res.metrics["steady_rms_error_m"], clean.metrics["steady_rms_error_m"]
    r, r0 = matched_ratio(res, duration_s), matched_ratio(clean, duration_s)
    print(f"\nsteady RMS {1e3 * rms:.1f} mm (clean {1e3 * rms0:.1f} mm), over the matched offline run "
          f"{r:.3f} (clean {r0:.3f}), offboard from t = {res.log['t_vehicle_s'][0]:.2f} s "
          f"(clean {clean.log['t_vehicle_s'][0]:.2f} s); spoofer sent {sent}, drops {drops}")
    assert abs(r - r0) <= 0.10 * r0, (r, r0)
    if abs(res.log["t_vehicle_s"][0] - clean.log["t_vehicle_s"][0]) < 0.1:   # the same start
        assert abs(rms - rms0) <= 0.10 * rms0, (rms, rms0)
    # The spoofer kept up its 500 frames/s over the flight (wall time: a lockstep flight runs
    # faster than real time, so it lasts a fraction of a second to a few seconds of wall time).
    assert sent >= 0.5 * 500.0 * spoof_s and sent >= 50, (sent, spoof_s)
    # Counted: by address once bound, as not believed before (the rest were sent after the
    # companion closed its socket).
    assert drops["dropped_source"] + drops["dropped_before_bind"] > 0.5 * sent
    assert drops["dropped_source"] > 0
    assert drops["moves"] == 0


@pytest.mark.parametrize("when", ["before", "mid"])
def test_spoofer_cannot_redirect_or_fool_a_signed_flight(tmp_path, signed_clean, when):
    kf, clean = signed_clean
    res, drops, sent, events, bad_sigs = flight(tmp_path, when, key_file=kf, spoof=when)
    check_spoofed(res, drops, sent, clean)
    assert bad_sigs == 0                # the spoofer never spoke to the vehicle


@pytest.fixture(scope="module")
def unsigned_clean(tmp_path_factory):
    res, *_ = flight(tmp_path_factory.mktemp("clean"), "clean")
    assert res.outcome is Outcome.COMPLETED, res.reason
    return res


@pytest.mark.parametrize("when", ["connected", "mid"])
def test_spoofer_from_another_address_cannot_take_an_unsigned_flight(tmp_path, unsigned_clean, when):
    # Unsigned, whoever sends the first heartbeat is bound to (docs/reliability.md): so
    # the spoofer starts once the companion has identified the vehicle, still before arming.
    res0 = unsigned_clean
    res, drops, sent, events, _ = flight(tmp_path, "spoofed", spoof=when)
    check_spoofed(res, drops, sent, res0)
    warnings = [t for lv, t in events if lv == "warn"]
    assert any("not authenticated" in t and "--signing-key" in t for t in warnings), warnings
    assert any("ignoring a heartbeat of the vehicle's system" in t for t in warnings), warnings


@pytest.mark.soak
@pytest.mark.parametrize("when", ["before", "mid"])
def test_spoofer_against_a_real_time_signed_flight(tmp_path, when):
    """The same in real time, where 500 frames/s is 500 frames per second of flight (lockstep
    runs faster than real time): 10 s of trajectory, ~20 s of wall time each."""
    kf = key(tmp_path)
    res0, *_ = flight(tmp_path, "clean", key_file=kf, lockstep=False, duration_s=10.0)
    assert res0.outcome is Outcome.COMPLETED, res0.reason
    res, drops, sent, _, _ = flight(tmp_path, when, key_file=kf, spoof=when, lockstep=False, duration_s=10.0)
    check_spoofed(res, drops, sent, res0, duration_s=10.0)
    assert sent[0] > 4000
