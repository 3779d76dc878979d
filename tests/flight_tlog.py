"""What a flight's tlog (every MAVLink frame both ways) says about the hold and the touchdown,
judged from the autopilot's own telemetry and independent of the companion's code: the same
figures for any version of it. No tests here."""
from __future__ import annotations

import math
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink2

COMPANION_SYSID = 245


def tlog_messages(path: Path) -> list:
    """The decoded frames in order (8-byte timestamp, then the frame, as TlogWriter writes)."""
    data = Path(path).read_bytes()
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    out, i = [], 0
    while i + 8 < len(data):
        i += 8
        n = data[i + 1] + 12 + (13 if data[i + 2] & 0x01 else 0) if data[i] == 0xFD else data[i + 1] + 8
        for m in mav.parse_buffer(data[i:i + n]) or []:
            if m.get_type() != "BAD_DATA":
                out.append(m)
        i += n
    return out


def hold_and_touchdown(tlog: Path, trajectory_end_vehicle_s: float, band_m: float = 0.3,
                       settled_m_s: float = 0.2) -> dict:
    """From the trajectory's end to the companion's NAV_LAND: the largest height and horizontal
    departures from where the hold began (the first sample after the trajectory's end moving
    sideways at no more than `settled_m_s`: braking from the trajectory's speed is not
    holding); and the fastest descent (LOCAL_POSITION_NED vz) below
    `band_m` above the ground, from the trajectory's end until EXTENDED_SYS_STATE says on the
    ground (or the heartbeat disarmed). The ground: z of the first position before arming."""
    msgs = tlog_messages(tlog)
    ground_z = None
    hold0 = None
    alt_err = pos_err = 0.0
    touchdown = 0.0
    land_sent = down = False
    t_end_ms = 1000.0 * trajectory_end_vehicle_s
    for m in msgs:
        kind = m.get_type()
        src = m.get_srcSystem()
        if src == COMPANION_SYSID:
            if kind == "COMMAND_LONG" and m.command == mavlink2.MAV_CMD_NAV_LAND:
                land_sent = True
            continue
        if kind == "EXTENDED_SYS_STATE" and hold0 is not None and m.landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND:
            down = True
        if kind != "LOCAL_POSITION_NED":
            continue
        if ground_z is None:
            ground_z = m.z
        if m.time_boot_ms < t_end_ms:
            continue
        h = ground_z - m.z
        if not land_sent and (hold0 is not None or math.hypot(m.vx, m.vy) <= settled_m_s):
            if hold0 is None:
                hold0 = (m.x, m.y, h)
            alt_err = max(alt_err, abs(h - hold0[2]))
            pos_err = max(pos_err, math.hypot(m.x - hold0[0], m.y - hold0[1]))
        if not down and h < band_m:
            touchdown = max(touchdown, m.vz)
    return {"hold_alt_err_m": alt_err, "hold_pos_err_m": pos_err, "touchdown_m_s": touchdown,
            "held": hold0 is not None, "land_sent": land_sent}

