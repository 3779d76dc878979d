"""The newest of each telemetry message the companion reads, kept as it arrives."""
from __future__ import annotations

import math
from collections import deque

from pymavlink.dialects.v20 import common as mavlink2

from quadlink.base import frames
from quadlink.companion.messages import Target


class Telemetry:
    """The newest of each message the companion uses, with its arrival time (companion clock)."""

    def __init__(self, vehicle: Target):
        self.vehicle = vehicle
        self.heartbeat = None
        self.heartbeat_t = -math.inf
        self.attitude = None
        self.attitude_t = -math.inf
        self.position = None  # LOCAL_POSITION_NED
        self.position_t = -math.inf
        self.landed_state = mavlink2.MAV_LANDED_STATE_UNDEFINED
        self.statustexts: deque = deque(maxlen=20)  # (t, severity, text)
        self._chunks: dict[int, list[str]] = {}
        self.attitude_count = 0
        self.position_count = 0
        self.heartbeat_count = 0

    def update(self, msg, now: float) -> bool:
        """Returns True if the message came from the vehicle and was one we keep."""
        if msg.get_srcSystem() != self.vehicle.sysid:
            return False
        kind = msg.get_type()
        if kind == "ATTITUDE":
            self.attitude, self.attitude_t = msg, now
            self.attitude_count += 1
        elif kind == "LOCAL_POSITION_NED":
            self.position, self.position_t = msg, now
            self.position_count += 1
        elif kind == "HEARTBEAT":
            if msg.get_srcComponent() != self.vehicle.compid:
                return False
            self.heartbeat, self.heartbeat_t = msg, now
            self.heartbeat_count += 1
        elif kind == "EXTENDED_SYS_STATE":
            self.landed_state = msg.landed_state
        elif kind == "STATUSTEXT":
            return self._statustext(msg, now)
        else:
            return False
        return True

    def _statustext(self, msg, now: float) -> bool:
        """Keep a STATUSTEXT; MAVLink 2 splits texts over 50 characters into chunks that share
        a nonzero `id` (chunk_seq 0, 1, ...), the last one shorter than 50. True when a whole
        text has arrived."""
        raw = msg.text.encode("utf-8", "replace") if isinstance(msg.text, str) else bytes(msg.text)
        full = len(raw) >= 50 and b"\x00" not in raw
        text = raw.split(b"\x00", 1)[0].decode("utf-8", "replace")
        chunk_id = getattr(msg, "id", 0) or 0
        if chunk_id == 0:
            self.statustexts.append((now, msg.severity, text))
            return True
        parts = self._chunks.setdefault(chunk_id, [])
        if getattr(msg, "chunk_seq", 0) == 0:
            parts.clear()
        parts.append(text)
        if full and len(parts) < 20:
            return False  # more to come
        del self._chunks[chunk_id]
        self.statustexts.append((now, msg.severity, "".join(parts)))
        return True

    @property
    def armed(self) -> bool:
        return bool(self.heartbeat and self.heartbeat.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def alt_m(self) -> float:
        """Height above the local origin (NWU z) [m]; NaN before the first position."""
        return -self.position.z if self.position is not None else math.nan

    def telemetry_age(self, now: float) -> float:
        return now - min(self.attitude_t, self.position_t)

    def position_nwu(self):
        p = self.position
        return frames.ned_to_nwu((p.x, p.y, p.z))

    def yaw_nwu(self) -> float:
        a = self.attitude
        return frames.euler_ned_to_nwu((a.roll, a.pitch, a.yaw))[2]

    def texts_since(self, t0: float, max_severity: int = mavlink2.MAV_SEVERITY_WARNING) -> list[str]:
        return [txt for (t, sev, txt) in self.statustexts if t >= t0 and sev <= max_severity]
