"""Preflight as a pilot does it: wait until the autopilot itself says it is ready, and say
what is still missing while waiting.

A cold autopilot is not ready for tens of seconds after boot (ArduCopter's EKF uses GPS ~40 s
after boot, PX4 SITL is ready after 31-37 s): no LOCAL_POSITION_NED yet, a GPS without a fix,
SYS_STATUS with the pre-arm check unhealthy, and "PreArm: ..." / "Preflight Fail: ..." texts.
`readiness(tel, now)` splits what it sees into what blocks arming and what explains it (GPS fix
and satellites from GPS_RAW_INT, unhealthy SYS_STATUS sensors, the autopilot's own pre-arm
texts); the mission waits up to its preflight timeout and, on giving up, names both.
"""
from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink2

from quadlink.companion.actions import Notice, Send
from quadlink.companion.messages import command_long, message_interval, request_message
from quadlink.companion.missionconfig import TELEMETRY_MAX_HZ

# STATUSTEXT openings with which PX4 and ArduPilot explain why they will not arm.
PREARM_PREFIXES = ("PreArm", "Preflight Fail", "Arming denied", "Arm:", "Preflight")
PREARM_TEXT_MAX_AGE_S = 60.0  # ArduPilot repeats its pre-arm failures every 30 s
PREARM_TEXTS_KEPT = 6  # a flood of texts must not grow memory or the progress line

_SENSOR_NAMES = {k: v.name.replace("MAV_SYS_STATUS_SENSOR_", "").replace("MAV_SYS_STATUS_", "")
                 for k, v in mavlink2.enums["MAV_SYS_STATUS_SENSOR"].items()
                 if k & (k - 1) == 0 and k < mavlink2.MAV_SYS_STATUS_EXTENSION_USED}
PREARM = mavlink2.MAV_SYS_STATUS_PREARM_CHECK


def is_prearm_text(text: str) -> bool:
    return text.startswith(PREARM_PREFIXES)


def unhealthy_sensors(sys_status) -> list[str]:
    """Names of the SYS_STATUS bits present and enabled but not healthy (pre-arm check aside)."""
    bad = (sys_status.onboard_control_sensors_present & sys_status.onboard_control_sensors_enabled
           & ~sys_status.onboard_control_sensors_health)
    return [name for bit, name in sorted(_SENSOR_NAMES.items()) if bad & bit and bit != PREARM]


def prearm_failing(sys_status) -> bool:
    """The autopilot reports a pre-arm check and says it does not pass."""
    s = sys_status
    return bool(s.onboard_control_sensors_present & s.onboard_control_sensors_enabled & PREARM
                and not s.onboard_control_sensors_health & PREARM)


def gps_text(gps) -> str:
    e = mavlink2.enums["GPS_FIX_TYPE"].get(gps.fix_type)
    fix = e.name.replace("GPS_FIX_TYPE_", "").replace("_", " ").lower() if e else str(gps.fix_type)
    sats = "unknown" if gps.satellites_visible == 255 else str(gps.satellites_visible)
    return f"GPS {fix}, {sats} satellites"


def readiness(tel, now: float) -> tuple[list[str], list[str]]:
    """(what blocks arming, what explains it) from the autopilot's own telemetry.

    A failing pre-arm check blocks while the autopilot is still acquiring (a GPS without a 3D
    fix, a sensor or the AHRS unhealthy): that passes by waiting. With everything healthy it
    does not block: the arm request then gets the autopilot's own reason (a battery too low
    to arm does not pass by waiting)."""
    blocking, info = [], []
    s = tel.sys_status
    gps_short = tel.gps is not None and tel.gps.fix_type < mavlink2.GPS_FIX_TYPE_3D_FIX
    bad = unhealthy_sensors(s) if s is not None else []
    if s is not None and prearm_failing(s) and (bad or gps_short):
        blocking.append("the autopilot's pre-arm checks do not pass yet (SYS_STATUS)")
    if gps_short:
        info.append(gps_text(tel.gps))
    if bad:
        info.append("unhealthy: " + ", ".join(bad))
    texts = tel.prearm_texts_since(now - PREARM_TEXT_MAX_AGE_S)
    if texts:
        info.append("the autopilot says: " + "; ".join(texts))
    return blocking, info


def preflight_problems(ms, now: float) -> list[str]:
    """What keeps the Mission `ms` in preflight, besides the autopilot's own readiness."""
    t, cfg = ms.tel, ms.cfg
    problems = []
    if t.heartbeat is None:
        problems.append("no heartbeat")
    elif t.heartbeat.system_status in (mavlink2.MAV_STATE_CRITICAL, mavlink2.MAV_STATE_EMERGENCY,
                                       mavlink2.MAV_STATE_FLIGHT_TERMINATION):
        problems.append(f"autopilot reports system status {t.heartbeat.system_status} (critical)")
    problems += ms.prm.problems()
    if not ms.loop_is_ready:
        problems.append("the setpoint loop is not set up")
    if now - t.attitude_t > cfg.telemetry_fresh_s:
        problems.append("no ATTITUDE telemetry (attitude estimate)")
    if now - t.position_t > cfg.telemetry_fresh_s:
        problems.append("no LOCAL_POSITION_NED telemetry (position estimate)")
    if t.attitude is not None and not all(math.isfinite(v) for v in (t.attitude.roll, t.attitude.pitch, t.attitude.yaw)):
        problems.append("attitude estimate is not finite")
    if t.position is not None and not all(math.isfinite(v) for v in (t.position.x, t.position.y, t.position.z)):
        problems.append("position estimate is not finite")
    refused = ms.cmds.done.get(mavlink2.MAV_CMD_REQUEST_MESSAGE, 0) != mavlink2.MAV_RESULT_ACCEPTED
    if ms.watch.version_pending(now, t, refused and mavlink2.MAV_CMD_REQUEST_MESSAGE in ms.cmds.done):
        problems.append("autopilot version not known yet (AUTOPILOT_VERSION requested)")
    return problems


class PreflightWatch:
    """The waiting part of preflight (sans-I/O, fed `now`): asks for the streams and the
    autopilot's version, asks again for telemetry that has not come (an autopilot still
    booting may not have taken the first request), and every `progress_s` says what is still
    missing. `emit` is the mission's output."""

    def __init__(self, cfg, profile, vehicle, emit):
        self.cfg, self.profile, self.vehicle = cfg, profile, vehicle
        self._emit = emit
        self.t0 = None
        self._next_progress = math.inf
        self._next_streams = math.inf
        self._version_asks = 0
        self._next_version = math.inf
        self._version_said = False

    def start(self, now: float) -> None:
        self.t0 = now
        self._next_progress = now + self.cfg.preflight_progress_s
        self._request_streams(now)
        self._ask_version(now)
        self._emit(Send(command_long(self.vehicle, mavlink2.MAV_CMD_GET_HOME_POSITION)))

    def _request_streams(self, now: float) -> None:
        v, cfg = self.vehicle, self.cfg
        # PX4 streams an onboard link at up to ~250 Hz; asking for more is refused by some
        # autopilots (the bundled vehicle) and silently capped by others.
        rate = min(cfg.rate_hz, TELEMETRY_MAX_HZ)
        for msg_id, hz in ((mavlink2.MAVLINK_MSG_ID_ATTITUDE, rate),
                           (mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, rate),
                           (mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 5.0),
                           (mavlink2.MAVLINK_MSG_ID_SYS_STATUS, 1.0),
                           (mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT, 1.0)):
            self._emit(Send(message_interval(v, msg_id, hz)))
        self._next_streams = now + cfg.stream_retry_s

    def _ask_version(self, now: float) -> None:
        self._version_asks += 1
        self._emit(Send(request_message(self.vehicle, mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION)))
        self._next_version = now + self.cfg.version_wait_s / 3.0

    def version_pending(self, now: float, tel, refused: bool) -> bool:
        """Still waiting for AUTOPILOT_VERSION? Not once it came, was refused, or the wait is over."""
        if tel.version is not None:
            if not self._version_said:
                self._version_said = True
                self._emit(Notice(f"autopilot version: {self.profile.name} {tel.version}"))
            return False
        if refused or now - self.t0 >= self.cfg.version_wait_s:
            if not self._version_said:
                self._version_said = True
                self._emit(Notice("the autopilot did not say its version (AUTOPILOT_VERSION): setpoint "
                                  "levels are not checked against it", "warn"))
            return False
        if now >= self._next_version and self._version_asks < 3:
            self._ask_version(now)
        return True

    def tick(self, now: float, tel, problems: list[str], info: list[str]) -> None:
        if now - tel.attitude_t > self.cfg.telemetry_fresh_s or now - tel.position_t > self.cfg.telemetry_fresh_s:
            if now >= self._next_streams:
                self._request_streams(now)
        if now >= self._next_progress:
            self._next_progress = now + self.cfg.preflight_progress_s
            waited = now - self.t0
            self._emit(Notice(f"preflight: waited {waited:.0f} s of {self.cfg.preflight_timeout_s:g} s for: "
                              + "; ".join(problems + info)))
