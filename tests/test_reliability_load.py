"""Two ground stations and a 250 Hz companion on one vehicle (issue 5, the load point).

"Two GCS clients and a companion at 250 Hz for 60 s: telemetry keeps >= 95 % of its rate, the
flight's steady RMS stays within 20 % of a clean run, memory does not grow." The CI run lasts
the 12 s flight; the full run is 60 s:

    QUADLINK_LOAD_S=60 python -m pytest -s tests/test_reliability_load.py

The vehicle (real time) and the two ground stations (one child process, one socket each) are
child processes; the companion flies here with `fly()` at 250 Hz. The ground stations talk to
the vehicle's gcs link as QGroundControl does: HEARTBEAT at 1 Hz, SET_MESSAGE_INTERVAL for two
streams, the whole parameter list once (missing indices asked again), then PARAM_REQUEST_READ
and REQUEST_MESSAGE (AUTOPILOT_VERSION) once a second each. The gcs link is multi-peer
(sim_bridge.server.UdpLink), so both get every stream; both ask for the same rates (the
intervals are per link, as on PX4).

The clean baseline is this file's own flight at 250 Hz: test_reliability_flood's flies at
100 Hz, so its flight is not a baseline for this one.
"""
from __future__ import annotations

import json
import os
import re
import select
import subprocess
import sys

import pytest

from quadlink.companion.mission import Outcome
from quadlink.companion.offboard import fly

from test_fly_support import ENV, REPO, assert_estimates_in_bounds, fly_config, vehicle_process
from test_reliability_flood import attitude_rate_hz, rss_kb

LOAD_S = float(os.environ.get("QUADLINK_LOAD_S", "12"))
SCENARIO = "disturbed_unknown_drag"
CONTROL_HZ = 250.0
N_GCS = 2
GCS_STREAMS = {"ATTITUDE": (30, 50.0), "GLOBAL_POSITION_INT": (33, 10.0)}  # name: (msg id, Hz)
RSS_GROWTH_MAX_KB = 8_000  # as test_reliability_flood: no growth beyond allocator noise

GCS = r"""
import json, os, select, socket, sys, time
os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as m

port, n_clients, streams = int(sys.argv[1]), int(sys.argv[2]), json.loads(sys.argv[3])
VEH = ("127.0.0.1", port)
READ_NAMES = ("MPC_LAND_SPEED", "COM_DISARM_LAND")  # parameters nobody else touches


class Gcs:
    def __init__(self, k):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.sysid = 255 - k
        self.mav = m.MAVLink(None, self.sysid, 190)
        self.mav.robust_parsing = True
        self.counts = {}
        self.params, self.param_count = set(), None
        self.interval_acks = 0
        self.read_name = READ_NAMES[k % len(READ_NAMES)]
        self.reads_sent = self.reads_answered = self.req_sent = self.req_acked = 0
        self.measuring = False

    def send(self, msg):
        self.sock.sendto(msg.pack(self.mav), VEH)
        self.mav.seq = (self.mav.seq + 1) % 256

    def pump(self):
        while True:
            try:
                data = self.sock.recv(65536)
            except BlockingIOError:
                return
            for msg in self.mav.parse_buffer(data) or []:
                t = msg.get_type()
                if t == "BAD_DATA":
                    continue
                self.counts[t] = self.counts.get(t, 0) + 1
                if t == "PARAM_VALUE":
                    self.params.add(msg.param_index)
                    self.param_count = msg.param_count
                    if self.measuring and msg.param_id == self.read_name:
                        self.reads_answered += 1
                elif t == "COMMAND_ACK" and msg.target_system == self.sysid and msg.result == 0:
                    if msg.command == 511:
                        self.interval_acks += 1
                    elif msg.command == 512 and self.measuring:
                        self.req_acked += 1

    def set_up_done(self):
        return self.interval_acks >= len(streams) and self.param_count is not None and len(self.params) == self.param_count


gcs = [Gcs(k) for k in range(n_clients)]
hb = m.MAVLink_heartbeat_message(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE, 3)
t0 = time.monotonic()
next_hb = next_retry = t0
for g in gcs:
    g.send(hb)
    g.send(m.MAVLink_param_request_list_message(1, 1))
while not all(g.set_up_done() for g in gcs):
    now = time.monotonic()
    if now - t0 > 20.0:
        print(json.dumps({"error": "set-up timed out", "counts": [g.counts for g in gcs]}), flush=True)
        sys.exit(1)
    if now >= next_hb:
        for g in gcs:
            g.send(hb)
        next_hb += 1.0
    if now >= next_retry:  # the intervals until acknowledged, then the missing parameters
        for g in gcs:
            if g.interval_acks < len(streams):
                for msg_id, hz in streams.values():
                    g.send(m.MAVLink_command_long_message(1, 1, 511, 0, msg_id, 1e6 / hz, 0, 0, 0, 0, 0))
            elif now > t0 + 1.0 and g.param_count is not None:
                for i in sorted(set(range(g.param_count)) - g.params)[:20]:
                    g.send(m.MAVLink_param_request_read_message(1, 1, b"", i))
        next_retry = now + 0.5
    select.select([g.sock for g in gcs], [], [], 0.02)
    for g in gcs:
        g.pump()
for g in gcs:
    g.pump()
    g.measuring = True
start = {id(g): dict(g.counts) for g in gcs}
tw0 = time.monotonic()
print("ready", json.dumps({"params": [len(g.params) for g in gcs], "set_up_s": tw0 - t0}), flush=True)
next_hb, next_read, next_req = tw0, tw0 + 0.3, tw0 + 0.6
while True:
    now = time.monotonic()
    if now >= next_hb:
        for g in gcs:
            g.send(hb)
        next_hb += 1.0
    if now >= next_read:
        for g in gcs:
            g.send(m.MAVLink_param_request_read_message(1, 1, g.read_name.encode(), -1))
            g.reads_sent += 1
        next_read += 1.0
    if now >= next_req:
        for g in gcs:
            g.send(m.MAVLink_command_long_message(1, 1, 512, 0, m.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))
            g.req_sent += 1
        next_req += 1.0
    r, _, _ = select.select([sys.stdin] + [g.sock for g in gcs], [], [], max(0.0, min(next_hb, next_read, next_req) - now))
    for g in gcs:
        g.pump()
    if sys.stdin in r:  # "stop" (or EOF): report
        break
tw1 = time.monotonic()
end = {id(g): dict(g.counts) for g in gcs}
time.sleep(0.1)  # the answers to the last requests (not counted in the rates)
for g in gcs:
    g.pump()
out = []
for g in gcs:
    n = {t: c - start[id(g)].get(t, 0) for t, c in end[id(g)].items()}
    out.append({"window_s": tw1 - tw0, "rates": {t: n.get(t, 0) / (tw1 - tw0) for t in (*streams, "HEARTBEAT")},
                "params": len(g.params), "param_count": g.param_count,
                "reads": [g.reads_sent, g.reads_answered], "requests": [g.req_sent, g.req_acked]})
print(json.dumps(out), flush=True)
"""


class Gcs:
    """The ground stations' child process (two sockets, one process)."""

    def __init__(self, gcs_port: int):
        streams = {name: [msg_id, hz] for name, (msg_id, hz) in GCS_STREAMS.items()}
        self.proc = subprocess.Popen([sys.executable, "-c", GCS, str(gcs_port), str(N_GCS), json.dumps(streams)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, env=ENV, cwd=REPO)
        r, _, _ = select.select([self.proc.stdout], [], [], 30.0)
        line = self.proc.stdout.readline() if r else ""
        if not line.startswith("ready"):
            self.proc.kill()
            raise AssertionError(f"ground stations not ready: {line!r} {self.proc.stderr.read()}")
        self.setup = json.loads(line.split(None, 1)[1])

    def stop(self) -> list:
        out, err = self.proc.communicate("stop\n", timeout=15.0)
        assert self.proc.returncode == 0, err
        return json.loads(out.strip().splitlines()[-1])

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.communicate()


def flight(tmp_path, name, with_gcs: bool):
    """One real-time flight at 250 Hz; RSS of the vehicle and of this process (the companion)
    after the first 2 s of trajectory and 0.5 s before its end."""
    with vehicle_process(SCENARIO, lockstep=False) as (proc, port):
        gcs_port = int(re.search(r"gcs=(\d+)", proc.ready_line).group(1))
        gcs = Gcs(gcs_port) if with_gcs else None
        rss = {"vehicle": [], "companion": []}
        marks = [min(2.0, LOAD_S / 4), LOAD_S - 0.5]
        try:
            def status(info):
                tau = info.get("tau_s")
                if marks and tau is not None and tau >= marks[0]:
                    marks.pop(0)
                    rss["vehicle"].append(rss_kb(proc.pid))
                    rss["companion"].append(rss_kb(os.getpid()))
            cfg = fly_config(port, tmp_path / name, scenario=SCENARIO, duration_s=LOAD_S,
                             rate_hz=CONTROL_HZ, status=status, mission=dict(want_lockstep=False))
            res = fly(cfg)
            gcs_out = gcs.stop() if gcs is not None else None
        finally:
            if gcs is not None:
                gcs.kill()
        assert_estimates_in_bounds(res, cfg.controller_obj)
    assert len(rss["vehicle"]) == 2, (rss, res.reason)
    return res, attitude_rate_hz(tmp_path / name / "flight.tlog"), rss, gcs_out, (gcs.setup if gcs else None)


@pytest.mark.soak
def test_two_ground_stations_and_a_250_hz_companion(tmp_path):
    clean, rate0, rss0, _, _ = flight(tmp_path, "clean", False)
    loaded, rate1, rss1, gcs, setup = flight(tmp_path, "load", True)
    assert clean.outcome is Outcome.COMPLETED, clean.reason
    assert loaded.outcome is Outcome.COMPLETED, loaded.reason
    r0, r1 = clean.metrics["steady_rms_error_m"], loaded.metrics["steady_rms_error_m"]
    dv = rss1["vehicle"][-1] - rss1["vehicle"][0]
    dc = rss1["companion"][-1] - rss1["companion"][0]
    print(f"\n{N_GCS} GCS + companion at {CONTROL_HZ:g} Hz for {LOAD_S:g} s of flight "
          f"(GCS set-up: {setup['params']} parameters in {setup['set_up_s']:.2f} s):")
    for k, g in enumerate(gcs):
        rates = ", ".join(f"{t} {g['rates'][t]:.2f} Hz of {hz:g} ({100 * g['rates'][t] / hz:.1f} %)"
                          for t, (_, hz) in GCS_STREAMS.items())
        print(f"  GCS {k + 1}: {rates}, HEARTBEAT {g['rates']['HEARTBEAT']:.2f} Hz over {g['window_s']:.1f} s; "
              f"param reads answered {g['reads'][1]}/{g['reads'][0]}, REQUEST_MESSAGE acked "
              f"{g['requests'][1]}/{g['requests'][0]}")
    print(f"  companion loop {clean.loop['achieved_hz']:.1f} / {loaded.loop['achieved_hz']:.1f} Hz (clean / load), "
          f"deadline misses {clean.loop['deadline_misses']} / {loaded.loop['deadline_misses']}")
    print(f"  companion ATTITUDE {rate1:.1f} Hz vs {rate0:.1f} Hz clean ({100 * rate1 / rate0:.1f} %), "
          f"steady RMS {1e3 * r1:.1f} mm vs {1e3 * r0:.1f} mm ({100 * (r1 / r0 - 1):+.1f} %)")
    print(f"  RSS vehicle {rss1['vehicle'][0]} -> {rss1['vehicle'][-1]} kB ({dv:+d}), companion "
          f"{rss1['companion'][0]} -> {rss1['companion'][-1]} kB ({dc:+d}); clean run: vehicle "
          f"{rss0['vehicle'][0]} -> {rss0['vehicle'][-1]}, companion {rss0['companion'][0]} -> {rss0['companion'][-1]} kB")
    # the companion ran at 250 Hz: its scheduler's period, and the telemetry it asked for at that
    # rate arrived at it (the vehicle paces its streams in simulated time, so this holds on a
    # busy host too). The loop's achieved rate is printed, not asserted: it depends on the host,
    # not on the ground stations (232.7 Hz, 1278 missed deadlines in one 60 s run while other
    # engineers' tests loaded the 2-core VM, load average 2.3; 249.8-250.0 Hz otherwise).
    for res in (clean, loaded):
        assert res.loop["rate_hz"] == CONTROL_HZ and res.loop["period_ms"] == pytest.approx(4.0), res.loop
    assert rate0 >= 0.95 * CONTROL_HZ, rate0
    # every ground station got every stream at its rate (and not twice: <= 105 %)
    for k, g in enumerate(gcs):
        for t, (_, hz) in GCS_STREAMS.items():
            assert 0.95 * hz <= g["rates"][t] <= 1.05 * hz, (k, t, g["rates"][t], hz)
        assert g["params"] == g["param_count"] > 0, g
        assert g["reads"][0] >= LOAD_S - 1 and g["reads"][0] - 1 <= g["reads"][1] <= g["reads"][0], g
        assert g["requests"][0] - 1 <= g["requests"][1] <= g["requests"][0], g
    # the companion's telemetry and the flight, against the clean run (the flood test's margins)
    assert rate1 >= 0.95 * rate0
    assert r1 <= 1.2 * r0 + 0.002
    assert dv < RSS_GROWTH_MAX_KB and dc < RSS_GROWTH_MAX_KB
