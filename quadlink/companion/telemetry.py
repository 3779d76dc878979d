"""The newest of each telemetry message the companion reads, kept as it arrives.

Heights are from the take-off point, never from the estimator's origin: PX4's EKF origin can
sit 1-2 m above the ground, so LOCAL_POSITION_NED z alone would judge a take-off against the
wrong zero. The take-off point is where the vehicle armed (its LOCAL_POSITION_NED z then,
`mark_takeoff_point`), else HOME_POSITION's local z, else the origin."""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from quadlink.base import frames
from quadlink.companion.messages import Target
from quadlink.companion.preflight import PREARM_TEXTS_KEPT, is_prearm_text

HOME_Z_MAX_M = 1000.0  # a take-off point further than this from the origin is not believed


@dataclass(frozen=True, slots=True)
class AutopilotVersion:
    """AUTOPILOT_VERSION.flight_sw_version: major << 24 | minor << 16 | patch << 8 | type."""

    major: int
    minor: int
    patch: int
    kind: int  # FIRMWARE_VERSION_TYPE (255 official)

    @classmethod
    def of(cls, flight_sw_version: int) -> "AutopilotVersion":
        v = int(flight_sw_version) & 0xFFFFFFFF
        return cls(v >> 24, (v >> 16) & 0xFF, (v >> 8) & 0xFF, v & 0xFF)

    @property
    def known(self) -> bool:
        return (self.major, self.minor, self.patch) != (0, 0, 0)

    def at_least(self, major: int, minor: int) -> bool:
        return (self.major, self.minor) >= (major, minor)

    def __str__(self) -> str:
        kinds = {0: "dev", 64: "alpha", 128: "beta", 192: "rc", 255: ""}
        tail = kinds.get(self.kind, f"type {self.kind}")
        return f"{self.major}.{self.minor}.{self.patch}" + (f" {tail}" if tail else "")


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
        self.gps = None  # GPS_RAW_INT
        self.global_position = None  # GLOBAL_POSITION_INT (latitude, longitude, altitude AMSL)
        self.global_position_t = -math.inf
        self.sys_status = None  # SYS_STATUS
        self.version: AutopilotVersion | None = None  # AUTOPILOT_VERSION
        self.home_z_ned: float | None = None  # HOME_POSITION z: the take-off point, local frame [m]
        self.takeoff_z_ned: float | None = None  # LOCAL_POSITION_NED z where the vehicle armed [m]
        self._prearm: dict[str, float] = {}  # the autopilot's pre-arm texts -> when last said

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
            if not self._statustext(msg, now):
                return False
            text = self.statustexts[-1][2]
            if is_prearm_text(text):
                self._prearm.pop(text, None)
                self._prearm[text] = now
                while len(self._prearm) > PREARM_TEXTS_KEPT:
                    del self._prearm[next(iter(self._prearm))]
            return True
        elif msg.get_srcComponent() != self.vehicle.compid:
            return False  # the rest only from the autopilot itself
        elif kind == "GPS_RAW_INT":
            self.gps = msg
        elif kind == "SYS_STATUS":
            self.sys_status = msg
        elif kind == "GLOBAL_POSITION_INT":
            self.global_position, self.global_position_t = msg, now
        elif kind == "HOME_POSITION":
            if math.isfinite(msg.z) and abs(msg.z) < HOME_Z_MAX_M:
                self.home_z_ned = float(msg.z)
        elif kind == "AUTOPILOT_VERSION":
            self.version = AutopilotVersion.of(msg.flight_sw_version)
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
    def ground_z_ned(self) -> float:
        """Local NED z of the take-off point [m] (module docstring)."""
        if self.takeoff_z_ned is not None:
            return self.takeoff_z_ned
        return self.home_z_ned if self.home_z_ned is not None else 0.0

    @property
    def ground_known(self) -> bool:
        return self.takeoff_z_ned is not None or self.home_z_ned is not None

    def mark_takeoff_point(self) -> None:
        """Where the vehicle is now (on the ground, just armed) is the zero of heights."""
        p = self.position
        if p is not None and math.isfinite(p.z) and abs(p.z) < HOME_Z_MAX_M:
            self.takeoff_z_ned = float(p.z)

    @property
    def alt_m(self) -> float:
        """Height above the take-off point [m]; NaN before the first position."""
        return self.ground_z_ned - self.position.z if self.position is not None else math.nan

    def prearm_texts_since(self, t0: float) -> list[str]:
        return [text for text, t in self._prearm.items() if t >= t0]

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
