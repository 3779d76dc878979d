"""A spoofer for the link tests: plausible, unsigned vehicle telemetry (system 1, component 1)
sent as real pymavlink-encoded UDP datagrams to a companion's port from another address.

    python tests/spoof_vehicle.py PORT [--rate 500] [--duration S] [--wait]

Prints "spoofing from PORT" once its socket is open (with --wait, then waits for a line on
stdin before the first frame, so that a test can start it at an exact moment without the
interpreter's start-up delay), and on SIGTERM (or at the end of --duration) "sent N" and
exits 0. Not a test module (no test_ prefix).

What it claims, so a companion that believed it would fly badly or not at all: armed in
OFFBOARD (heartbeat), rolled 0.3 rad and pitched -0.2 rad, 2 m north of and 3 m above where
the vehicle is, falling at 1 m/s, every command accepted, hover thrust 0.9, offboard-loss
timeout 0.1 s, and a boot clock running from 50 s (for the restart check).
"""
from __future__ import annotations

import argparse
import signal
import socket
import sys
import time

from pymavlink.dialects.v20 import common as mavlink2

PX4_OFFBOARD = 6 << 16
BATCH_S = 0.01


def frames(codec, t_boot_ms: int) -> list[bytes]:
    armed = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED | mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    msgs = [
        mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4,
                                           armed, PX4_OFFBOARD, mavlink2.MAV_STATE_ACTIVE, 3),
        mavlink2.MAVLink_attitude_message(t_boot_ms, 0.3, -0.2, 1.0, 0.5, -0.5, 0.2),
        mavlink2.MAVLink_local_position_ned_message(t_boot_ms, 2.0, 0.0, -4.5, 0.0, 0.0, 1.0),
        mavlink2.MAVLink_attitude_message(t_boot_ms, 0.3, -0.2, 1.0, 0.5, -0.5, 0.2),
        mavlink2.MAVLink_local_position_ned_message(t_boot_ms, 2.0, 0.0, -4.5, 0.0, 0.0, 1.0),
        mavlink2.MAVLink_command_ack_message(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 245, 191),
        mavlink2.MAVLink_command_ack_message(mavlink2.MAV_CMD_DO_SET_MODE, 0, 0, 0, 245, 191),
        mavlink2.MAVLink_param_value_message(b"MPC_THR_HOVER", 0.9, 9, 3, 0),
        mavlink2.MAVLink_param_value_message(b"COM_OF_LOSS_T", 0.1, 9, 3, 1),
        mavlink2.MAVLink_extended_sys_state_message(0, mavlink2.MAV_LANDED_STATE_IN_AIR),
    ]
    return [m.pack(codec) for m in msgs]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("port", type=int)
    ap.add_argument("--rate", type=float, default=500.0, help="frames per second")
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--wait", action="store_true", help="wait for a line on stdin before sending")
    args = ap.parse_args(argv)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    codec = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    print(f"spoofing from {sock.getsockname()[1]}", flush=True)
    if args.wait and not sys.stdin.readline():
        return 0
    t0 = time.monotonic()
    sent, k = 0, 0
    per_batch = max(1, round(args.rate * BATCH_S))
    dest = ("127.0.0.1", args.port)
    while not stop and time.monotonic() - t0 < args.duration:
        t_boot = 50_000 + int(1000 * (time.monotonic() - t0))
        batch = frames(codec, t_boot)
        for _ in range(per_batch):
            try:
                sock.sendto(batch[k % len(batch)], dest)
                sent += 1
            except OSError:
                pass          # nobody listening yet (ICMP): keep going, as a spoofer would
            k += 1
        next_t = t0 + (k // per_batch) * BATCH_S
        delay = next_t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    print(f"sent {sent}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
