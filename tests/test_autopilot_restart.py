"""An autopilot restart mid-flight (a brown-out) ends the flight as a telemetry loss, exit 4,
with the restart named, and the controller never steps across it.

The vehicle is a stand-in autopilot on a real UDP socket speaking real pymavlink frames
(test_companion_mission.FakePX4 behind a socket): in offboard it goes silent for 0.4 s
(shorter than the 1 s offboard-loss timeout, so the restart, not the silence, must be
what ends the flight), then comes back as a freshly booted autopilot: disarmed, in its
default mode, `time_boot_ms` counting from zero, and its heartbeat first.
"""
from __future__ import annotations

import socket
import threading
import time

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from quadlink.companion.mission import Outcome
from quadlink.companion.offboard import fly

from test_companion_loop import ConstantController, fake_cfg
from test_companion_mission import FakePX4

PARAMS = {"MPC_THR_HOVER": 0.25, "COM_OF_LOSS_T": 1.0, "MIS_TAKEOFF_ALT": 1.0}


class RebootingPX4:
    """FakePX4 on a UDP socket (replies to the last sender) that can brown out."""

    def __init__(self):
        self.v = FakePX4(params=PARAMS)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.002)
        self.port = self.sock.getsockname()[1]
        self.peer = None
        self.rx = mavlink2.MAVLink(None)
        self.stop = threading.Event()
        self.th = threading.Thread(target=self._run, daemon=True)
        self.boot_t = time.monotonic()
        self.dark_until = 0.0
        self.rebooted_at = None
        self.last_ms_before = None

    def __enter__(self):
        self.th.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.th.join()
        self.sock.close()

    def brownout(self, dark_s: float) -> None:
        """Power lost now, back after `dark_s` as a new boot (called from another thread)."""
        self.dark_until = time.monotonic() + dark_s

    def _send(self, msgs):
        if self.peer is not None:
            for m in msgs:
                self.sock.sendto(m.pack(self.v.codec), self.peer)

    def _run(self):
        while not self.stop.is_set():
            wall = time.monotonic()
            dark = wall < self.dark_until
            if not dark and self.dark_until and self.rebooted_at is None:
                self.last_ms_before = int(1000 * (self.dark_until - self.boot_t))
                self.v = FakePX4(params=PARAMS)       # a fresh boot: disarmed, default mode
                self.boot_t, self.rebooted_at = wall, wall
            now = wall - self.boot_t
            try:
                data, addr = self.sock.recvfrom(65536)
                self.peer = addr
                msgs = self.rx.parse_buffer(data) or []
                if not dark:
                    for m in msgs:
                        self._send(self.v.handle(m, now))
            except socket.timeout:
                pass
            if not dark:
                self._send(self.v.tick(now))


def test_brownout_mid_flight_is_a_telemetry_loss_naming_the_restart(tmp_path):
    with RebootingPX4() as veh:
        ctrl = ConstantController()
        calls_at = {}

        def notice(text, level):
            if text.startswith("offboard: flying") and "t" not in calls_at:
                def later():
                    time.sleep(0.5)
                    calls_at["t"] = ctrl.calls
                    veh.brownout(0.4)
                threading.Thread(target=later, daemon=True).start()

        cfg = fake_cfg(veh.port, tmp_path, duration_s=30.0, controller_obj=ctrl, notice=notice)
        t0 = time.monotonic()
        res = fly(cfg)
        took = time.monotonic() - t0
    assert veh.rebooted_at is not None, "the stand-in never rebooted"
    assert res.outcome is Outcome.LINK_LOST and res.outcome.exit_code == 4, res.reason
    assert "autopilot restarted" in res.reason and "boot clock went back" in res.reason, res.reason
    assert took < 20.0
    # No controller step across the restart: the logged vehicle time never goes back (the
    # stand-in's 50 Hz telemetry serves two 100 Hz ticks) and none of it is from the new
    # boot (which starts at 0 ms; the old one was seconds in).
    t_veh = np.asarray(res.log["t_vehicle_s"])
    assert np.all(np.diff(t_veh) >= 0)
    assert t_veh.min() > 1.0 and t_veh.max() <= veh.last_ms_before / 1000.0 + 0.05
    # and the controller stopped being called while the autopilot was dark: at most the
    # ticks before the silence was noticed as stale
    assert ctrl.calls <= calls_at["t"] + 10, (ctrl.calls, calls_at["t"])


def test_bundled_vehicle_brownout_mid_flight_is_a_telemetry_loss_naming_the_restart(tmp_path):
    """The same against the bundled vehicle's brown-out hook (sim_bridge.server.brownout): in
    real time, since the outage is what the vehicle's clock does and lockstep would stall on
    it; 0.3 s of silence, then a new boot disarmed wherever the vehicle is (falling)."""
    from test_fly_support import fly_config, sim_config_file, vehicle_thread
    cfg_file = sim_config_file(tmp_path, outage_s=0.3)
    with vehicle_thread("nominal", lockstep=False, config=cfg_file) as server:
        fired = {}

        def notice(text, level):
            if text.startswith("offboard: flying") and not fired:
                fired["armed"] = True

                def later():
                    time.sleep(1.5)
                    fired["t_boot_s"] = server.vehicle.now
                    server.brownout()
                threading.Thread(target=later, daemon=True).start()

        cfg = fly_config(server.ports["api"], tmp_path / "log", duration_s=8.0,
                         notice=notice, mission=dict(want_lockstep=False))
        t0 = time.monotonic()
        res = fly(cfg)
        took = time.monotonic() - t0
        boots = server.vehicle.boots
    assert boots == 1 and "t_boot_s" in fired
    assert res.outcome is Outcome.LINK_LOST and res.outcome.exit_code == 4, res.reason
    assert "autopilot restarted" in res.reason, res.reason
    assert took < 15.0
    t_veh = np.asarray(res.log["t_vehicle_s"])
    assert np.all(np.diff(t_veh) >= 0) and t_veh.max() <= fired["t_boot_s"] + 0.05
    assert res.metrics["flight"]["exit_code"] == 4
