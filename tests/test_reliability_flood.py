"""10 000 junk datagrams per second at the vehicle while a companion flies (issue 5, point 4).

The CI run floods for the 12 s flight; the full run is 30 s:

    QUADLINK_FLOOD_S=30 python -m pytest -s tests/test_reliability_flood.py

The vehicle (real time) and the flooder are child processes; the companion flies here.
Junk = random bytes and MAVLink 2 frames with a wrong CRC (a flood of *valid* frames from
another address would, by design, take the link's replies: "every link replies to whoever
last spoke to it", as PX4 SITL; signing is the defence against that, test_reliability_signing).
"""
from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from quadlink.companion.mission import Outcome
from quadlink.companion.offboard import fly

from test_fly_support import ENV, REPO, assert_estimates_in_bounds, fly_config, vehicle_process

FLOOD_S = float(os.environ.get("QUADLINK_FLOOD_S", "12"))
RATE = 10_000
SCENARIO = "disturbed_unknown_drag"

FLOODER = r"""
import os, socket, sys, time
port, rate, dur = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
from pymavlink.dialects.v20 import common as m
c = m.MAVLink(None, 77, 1)
frames = []
for k in range(64):
    f = bytearray(m.MAVLink_command_long_message(1, 1, 400, 0, 1, 21196, 0, 0, 0, 0, 0).pack(c))
    f[-1] ^= 0xFF                                   # wrong CRC
    frames.append(bytes(f))
    frames.append(os.urandom(20 + k))
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
t0 = time.monotonic(); n = 0; batch = rate // 100
print("flooding", flush=True)
while time.monotonic() - t0 < dur:
    for i in range(batch):
        try:
            s.sendto(frames[(n + i) % len(frames)], ("127.0.0.1", port))
        except OSError:
            pass
    n += batch
    nxt = t0 + n / rate
    d = nxt - time.monotonic()
    if d > 0:
        time.sleep(d)
print(n, time.monotonic() - t0, flush=True)
"""


def rss_kb(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise AssertionError("no VmRSS")


def attitude_rate_hz(tlog_path) -> float:
    """ATTITUDE frames from the vehicle per second of the tlog, over its last 80 %."""
    data = tlog_path.read_bytes()
    i, ts = 0, []
    while i + 9 < len(data):
        t_us = int.from_bytes(data[i:i + 8], "big")
        f = data[i + 8:]
        if f[0] == 0xFD:
            n = 12 + f[1] + (13 if f[2] & 1 else 0)
            if f[5] == 1 and (f[7] | f[8] << 8 | f[9] << 16) == 30:
                ts.append(t_us * 1e-6)
        elif f[0] == 0xFE:
            n = 8 + f[1]
        else:
            break
        i += 8 + n
    ts = ts[len(ts) // 5:]
    return (len(ts) - 1) / (ts[-1] - ts[0])


def flight(tmp_path, name, flood: bool):
    with vehicle_process(SCENARIO, lockstep=False) as (proc, port):
        flooder = None
        rss = []
        if flood:
            flooder = subprocess.Popen([sys.executable, "-c", FLOODER, str(port), str(RATE), str(FLOOD_S + 8)],
                                       stdout=subprocess.PIPE, text=True, env=ENV, cwd=REPO)
            assert flooder.stdout.readline().startswith("flooding")
        try:
            def sample(text, level):
                if text.startswith("offboard: flying"):
                    rss.append(rss_kb(proc.pid))
            cfg = fly_config(port, tmp_path / name, scenario=SCENARIO, duration_s=FLOOD_S, notice=sample,
                             mission=dict(want_lockstep=False))
            res = fly(cfg)
            assert_estimates_in_bounds(res, cfg.controller_obj)
            rss.append(rss_kb(proc.pid))
        finally:
            if flooder is not None:
                flooder.kill()
                flooder.wait()
                flooder.stdout.close()
    return res, attitude_rate_hz(tmp_path / name / "flight.tlog"), rss


@pytest.mark.soak
def test_junk_flood_does_not_disturb_a_flight(tmp_path):
    clean, rate0, _ = flight(tmp_path, "clean", False)
    flooded, rate1, rss = flight(tmp_path, "flood", True)
    assert clean.outcome is Outcome.COMPLETED, clean.reason
    assert flooded.outcome is Outcome.COMPLETED, flooded.reason
    r0, r1 = clean.metrics["steady_rms_error_m"], flooded.metrics["steady_rms_error_m"]
    print(f"\nflood {RATE}/s for {FLOOD_S:g} s of flight: ATTITUDE {rate1:.1f} Hz vs {rate0:.1f} Hz clean "
          f"({100 * rate1 / rate0:.1f} %), steady RMS {1e3 * r1:.1f} mm vs {1e3 * r0:.1f} mm "
          f"({100 * (r1 / r0 - 1):+.1f} %), vehicle RSS {rss[0]} -> {rss[-1]} kB")
    assert rate1 >= 0.95 * rate0
    assert r1 <= 1.2 * r0 + 0.002
    assert rss[-1] - rss[0] < 8_000          # kB: no growth beyond allocator noise
