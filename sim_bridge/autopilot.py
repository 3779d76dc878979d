"""The bundled vehicle's MAVLink face: a sans-I/O autopilot state machine, PX4-like or
ArduCopter-like (`cfg.autopilot`, sim_bridge/personality.py).

Fed decoded pymavlink messages (`handle(msg, link, now, state)`) and the passage of time
(`tick(now, state)` at the control rate, `telemetry(now, state)`), it returns what to send
(`drain()`: (link, message) pairs, link None = every link) and what the inner loops must
track (`tick` returns an inner.*Demand, or None: motors off). No sockets, no clock: `now` is
the simulation time in seconds, so timeouts are tested with a fake clock.

PX4 personality (v1.14): HEARTBEAT custom_mode = main << 16 | sub << 24 (px4_custom_mode.h);
AUTO.LOITER (Hold) is the vehicle's own position hold, AUTO.TAKEOFF climbs to MIS_TAKEOFF_ALT
and then holds, AUTO.LAND descends at MPC_LAND_SPEED, AUTO.RTL climbs to RTL_RETURN_ALT, flies
home and lands, OFFBOARD tracks the latest setpoint and needs a fresh one to be entered (PX4:
"a stream at > 2 Hz"); setpoints are accepted in every mode.

ArduPilot personality (ArduCopter 4.2+): custom_mode = the Copter mode number; boots in
STABILIZE (no RC: idle on the ground, not enterable in flight), GUIDED holds its position until
a GUIDED setpoint arrives and then tracks it (NAV_TAKEOFF only in GUIDED, armed: climbs at
WPNAV_SPEED_UP to param7 above home), GUIDED_NOGPS tracks SET_ATTITUDE_TARGET only, LOITER
holds, RTL climbs to RTL_ALT, returns and lands, LAND descends at LAND_SPEED and disarms on
touchdown. SET_ATTITUDE_TARGET's thrust is a climb rate unless GUID_OPTIONS has bit 3; after
GUID_TIMEOUT without setpoints the vehicle levels and holds its altitude (still GUIDED).
Setpoints in other modes are rejected with a reason.

Every mode change is one entry of the personality's transition table (`TRANSITIONS` is
PX4's); firing an event that is not in it raises IllegalTransition, and every request that
would do so is refused first with a COMMAND_ACK and a STATUSTEXT.

Frames: MAVLink is NED/FRD; the state and the demands are NWU/FLU (the model's frames).
Every conversion goes through quadlink.base.frames.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from quadlink.base import frames  # noqa: E402

from . import inner  # noqa: E402
from .personality import PX4, REQUEST_EVENT, Event, Mode, ModeRefusal, Personality, personality  # noqa: E402,F401
from .physics import tilt_rad  # noqa: E402
from .vehicle_config import (CONTROL_RATE_HZ, LINK_NAMES, STREAM_NAMES, SimConfig,  # noqa: E402
                             check_lockstep_hz, gains_from_params, initial_param_values)

NAN = float("nan")
FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: skip checks (PX4, MAVLink)
EARTH_RADIUS_M = 6371000.0  # PX4 CONSTANTS_RADIUS_OF_EARTH
STATUSTEXT_LEN = 50
SETPOINT_MSG_TYPES = frozenset({"SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED",
                                "SET_ACTUATOR_CONTROL_TARGET"})
REJECT_TEXT_INTERVAL_S = 1.0
ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET = 32  # newer common.xml; not in pymavlink 2.4.50's enum

# PX4 px4_custom_mode.h
PX4_MAIN_MANUAL, PX4_MAIN_ALTCTL, PX4_MAIN_POSCTL, PX4_MAIN_AUTO = 1, 2, 3, 4
PX4_MAIN_ACRO, PX4_MAIN_OFFBOARD, PX4_MAIN_STABILIZED = 5, 6, 7
PX4_AUTO_READY, PX4_AUTO_TAKEOFF, PX4_AUTO_LOITER, PX4_AUTO_MISSION = 1, 2, 3, 4
PX4_AUTO_RTL, PX4_AUTO_LAND = 5, 6


def px4_custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


MODE_PX4 = {Mode.HOLD: (PX4_MAIN_AUTO, PX4_AUTO_LOITER), Mode.TAKEOFF: (PX4_MAIN_AUTO, PX4_AUTO_TAKEOFF),
            Mode.LAND: (PX4_MAIN_AUTO, PX4_AUTO_LAND), Mode.RTL: (PX4_MAIN_AUTO, PX4_AUTO_RTL),
            Mode.OFFBOARD: (PX4_MAIN_OFFBOARD, 0)}

TRANSITIONS: dict[tuple[Mode, Event], Mode] = PX4.transitions


class IllegalTransition(RuntimeError):
    """An event was fired in a mode whose row of TRANSITIONS does not have it."""

    def __init__(self, mode: Mode, event: Event):
        super().__init__(f"illegal transition: {event.value!r} in mode {mode.value}")
        self.mode, self.event = mode, event


class SetpointRejected(ValueError):
    """A setpoint that is non-finite, out of range or of an unsupported kind. `once`: say so in
    a STATUSTEXT the first time only (a message the personality does not take at all)."""

    def __init__(self, text: str, once: bool = False):
        super().__init__(text)
        self.once = once


@dataclass(frozen=True, slots=True)
class VehicleState:
    """What the vehicle knows about itself, NWU/FLU (the physics' frames)."""

    t_s: float
    x: tuple  # 12-state: x, y, z, vx, vy, vz, phi, theta, psi, phi_dot, theta_dot, psi_dot
    landed: bool = True
    crash_reason: str | None = None
    thrust_norm: float = 0.0  # what the rotors give, / F_max
    inner_status: inner.InnerStatus = inner.InnerStatus()

    @staticmethod
    def at_rest(t_s: float = 0.0, **kw) -> "VehicleState":
        return VehicleState(t_s, (0.0,) * 12, **kw)


@dataclass
class _NedView:
    """The state in MAVLink's frames, computed once per telemetry batch."""

    pos: tuple
    vel: tuple
    euler: tuple
    q: tuple
    rate_frd: tuple

    @staticmethod
    def of(s: VehicleState) -> "_NedView":
        x = s.x
        e_nwu = (x[6], x[7], x[8])
        rate_flu = frames.euler_rates_to_body_rates(e_nwu, (x[9], x[10], x[11]))
        return _NedView(frames.nwu_to_ned((x[0], x[1], x[2])), frames.nwu_to_ned((x[3], x[4], x[5])),
                        frames.euler_nwu_to_ned(e_nwu), frames.quat_nwu_to_ned(frames.euler_to_quat(e_nwu)),
                        frames.flu_to_frd(rate_flu))


# --------------------------------------------------------------------------- geodesy (PX4 map projection)

def local_to_global(north_m: float, east_m: float, lat0_deg: float, lon0_deg: float):
    """Azimuthal equidistant reprojection around home, as PX4's MapProjection."""
    lat0, lon0 = math.radians(lat0_deg), math.radians(lon0_deg)
    xr, yr = north_m / EARTH_RADIUS_M, east_m / EARTH_RADIUS_M
    c = math.hypot(xr, yr)
    if c < 1e-12:
        return lat0_deg, lon0_deg
    sc, cc = math.sin(c), math.cos(c)
    lat = math.asin(cc * math.sin(lat0) + xr * sc * math.cos(lat0) / c)
    lon = lon0 + math.atan2(yr * sc, c * math.cos(lat0) * cc - xr * math.sin(lat0) * sc)
    return math.degrees(lat), math.degrees(lon)


def global_to_local(lat_deg: float, lon_deg: float, lat0_deg: float, lon0_deg: float):
    lat0, lon0 = math.radians(lat0_deg), math.radians(lon0_deg)
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    cdl = math.cos(lon - lon0)
    arg = max(-1.0, min(1.0, math.sin(lat0) * math.sin(lat) + math.cos(lat0) * math.cos(lat) * cdl))
    c = math.acos(arg)
    k = 1.0 if abs(c) < 1e-12 else c / math.sin(c)
    north = k * (math.cos(lat0) * math.sin(lat) - math.sin(lat0) * math.cos(lat) * cdl) * EARTH_RADIUS_M
    east = k * math.cos(lat) * math.sin(lon - lon0) * EARTH_RADIUS_M
    return north, east


# --------------------------------------------------------------------------- the autopilot

_STREAM_IDS = {getattr(mavlink, f"MAVLINK_MSG_ID_{n}"): n for n in STREAM_NAMES}
_ONE_SHOT_EXTRA = {mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: "AUTOPILOT_VERSION"}
_SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
            | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
            | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
            | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_AHRS
            | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY | mavlink.MAV_SYS_STATUS_PREARM_CHECK)
FLIGHT_SW_VERSION = PX4.flight_sw_version  # "PX4 1.14.0 official"-like

SEV_CRITICAL, SEV_WARNING, SEV_NOTICE, SEV_INFO = (mavlink.MAV_SEVERITY_CRITICAL, mavlink.MAV_SEVERITY_WARNING,
                                                   mavlink.MAV_SEVERITY_NOTICE, mavlink.MAV_SEVERITY_INFO)
ACCEPTED, DENIED, UNSUPPORTED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_UNSUPPORTED
TEMP_REJECTED, FAILED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED, mavlink.MAV_RESULT_FAILED


@dataclass
class AutopilotStats:
    setpoints_accepted: int = 0
    setpoints_rejected: int = 0
    commands: int = 0
    commands_unsupported: int = 0
    ignored_messages: int = 0
    statustexts: int = 0
    not_for_us: int = 0          # commands, setpoints, param writes addressed to another system


class Autopilot:
    """PX4-like or ArduCopter-like autopilot (cfg.autopilot); see the module docstring. One
    instance per vehicle (all links)."""

    def __init__(self, cfg: SimConfig, unix_time_at_start_s: float = 0.0):
        self.cfg = cfg
        self.pers: Personality = personality(cfg.autopilot)
        self.param_defs = self.pers.param_defs
        self.param_by_name = self.pers.param_by_name
        self._param_index = {d.name: i for i, d in enumerate(self.param_defs)}
        self.sysid = cfg.identity.system_id
        self.compid = cfg.identity.component_id
        self.unix_t0 = unix_time_at_start_s
        v = cfg.vehicle
        self.thrust_max_n = v.thrust_max_n
        self.params = initial_param_values(cfg, self.param_defs)
        # The inner-loop gains are parameters only where they are served (PX4 names)
        self._gains_served = "MC_ROLLRATE_P" in self.param_by_name
        self.gains = gains_from_params(self.params) if self._gains_served else cfg.gains
        self.gains_version = 0
        self.stats = AutopilotStats()
        self._outbox: list = []
        self._streams = {link: self._default_streams(link) for link in LINK_NAMES}
        self._statustext_id = 0
        self._boot()

    # ------------------------------------------------------------------ state

    def _boot(self) -> None:
        self.mode = self.pers.boot_mode
        self.armed = False
        self.failsafe = False
        self.reboot_requested = False
        self._armed_at = 0.0
        self._took_off = False
        self._landed_since: float | None = 0.0
        self._crash_reported = False
        self._last_sp_t = -math.inf
        self._offboard_demand = None
        self._failsafe_land_at = math.inf
        self._target = None          # (north, west, up) hold / takeoff / land point, NWU
        self._ramp = None            # a straight-line goto in progress (Ramp)
        self._target_yaw = NAN
        self._rtl_phase = "climb"
        self._hold_on_ground = True
        self._takeoff_alt_up = NAN   # NWU z of the takeoff target
        self._reject_text_t = -math.inf
        self._reject_suppressed = 0
        self._said_once: set[str] = set()
        self._guided_tracking = False  # ArduPilot GUIDED: a setpoint took over from the hold
        self._guided_timed_out = False
        self._level_yaw = NAN
        self._consumed_mah = 0.0
        self._amps = 0.0
        self._last_tick = None
        self._state = VehicleState.at_rest()

    def reboot(self) -> None:
        """Back to power-on: parameters are kept (PX4 stores them), stream rates return to
        their defaults (SET_MESSAGE_INTERVAL is not persistent); the caller restarts the
        clock at 0."""
        self._boot()
        self._streams = {link: self._default_streams(link) for link in LINK_NAMES}

    def fire(self, event: Event) -> Mode:
        """Apply one transition of the personality's table; raises IllegalTransition if it has none."""
        to = self.pers.transitions.get((self.mode, event))
        if to is None:
            raise IllegalTransition(self.mode, event)
        self.mode = to
        return to

    def can(self, event: Event) -> bool:
        return (self.mode, event) in self.pers.transitions

    @property
    def custom_mode(self) -> int:
        return self.pers.custom_mode(self.mode)

    @property
    def mode_name(self) -> str:
        return self.pers.mode_name(self.mode)

    def _q(self, what: str) -> float:
        """A quantity in SI units from the personality's parameter for it."""
        return self.pers.quantity(self.params, what)

    @property
    def lockstep_steps(self) -> int:
        """1 kHz physics steps per received setpoint in lockstep."""
        return check_lockstep_hz(self.params["QL_LOCKSTEP_HZ"])

    def drain(self) -> list:
        out, self._outbox = self._outbox, []
        return out

    # ------------------------------------------------------------------ output helpers

    def _send(self, msg, link=None) -> None:
        self._outbox.append((link, msg))

    def statustext(self, severity: int, text: str) -> None:
        """To every link; longer than 50 characters: MAVLink 2 chunks (id, chunk_seq)."""
        self.stats.statustexts += 1
        data = text.encode("utf-8", "replace")
        if len(data) <= STATUSTEXT_LEN:
            self._send(mavlink.MAVLink_statustext_message(severity, data))
            return
        self._statustext_id = self._statustext_id % 65535 + 1
        chunks = [data[i:i + STATUSTEXT_LEN] for i in range(0, len(data), STATUSTEXT_LEN)]
        if len(chunks[-1]) == STATUSTEXT_LEN:
            chunks.append(b"")  # the last chunk must be short (or NUL-terminated)
        for seq, chunk in enumerate(chunks):
            self._send(mavlink.MAVLink_statustext_message(severity, chunk, self._statustext_id, seq))

    def _ack(self, msg, link, command: int, result: int, text: str | None = None,
             severity: int = SEV_CRITICAL) -> None:
        if text:
            self.statustext(severity, text)
        self._send(mavlink.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(),
                                                       msg.get_srcComponent()), link)

    def _for_us(self, target_system: int, target_component: int | None = None) -> bool:
        if target_system not in (0, self.sysid) or not (
                target_component is None or target_component in (0, self.compid)):
            self.stats.not_for_us += 1
            return False
        return True

    # ------------------------------------------------------------------ inputs

    def handle(self, msg, link: str, now: float, state: VehicleState) -> None:
        """One decoded message from `link`."""
        self._state = state
        kind = msg.get_type()
        h = getattr(self, "_on_" + kind, None)
        if h is None:
            self.stats.ignored_messages += 1
            return
        h(msg, link, now)

    def _on_HEARTBEAT(self, msg, link, now):
        pass  # peers are tracked by the transport ("reply to whoever spoke last")

    def _on_TIMESYNC(self, msg, link, now):
        if msg.tc1 == 0:
            self._send(mavlink.MAVLink_timesync_message(int(now * 1e9), msg.ts1), link)

    def _on_COMMAND_LONG(self, msg, link, now):
        if not self._for_us(msg.target_system, msg.target_component):
            return
        self._command(msg, link, now, msg.command,
                      (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7),
                      None)

    def _on_COMMAND_INT(self, msg, link, now):
        if not self._for_us(msg.target_system, msg.target_component):
            return
        self._command(msg, link, now, msg.command,
                      (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z), msg.frame)

    def _on_SET_MODE(self, msg, link, now):
        if not self._for_us(msg.target_system):
            return
        want = self.pers.decode_set_mode(msg.custom_mode)
        self._set_mode(msg, link, now, msg.base_mode, want, self.pers.set_mode_ack_command)

    def _on_MISSION_REQUEST_LIST(self, msg, link, now):
        if self._for_us(msg.target_system, msg.target_component):
            # No mission support: an empty plan, so ground stations finish their download.
            self._send(mavlink.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                             0, msg.mission_type), link)

    # -------------------------------------------------- parameters

    def _param_value(self, index: int):
        d = self.param_defs[index]
        return mavlink.MAVLink_param_value_message(d.name.encode(), self.params[d.name],
                                                   mavlink.MAV_PARAM_TYPE_REAL32, len(self.param_defs), index)

    def _on_PARAM_REQUEST_LIST(self, msg, link, now):
        if self._for_us(msg.target_system, msg.target_component):
            for i in range(len(self.param_defs)):
                self._send(self._param_value(i), link)

    def _on_PARAM_REQUEST_READ(self, msg, link, now):
        if not self._for_us(msg.target_system, msg.target_component):
            return
        if msg.param_index >= 0:
            if msg.param_index >= len(self.param_defs):
                self.statustext(SEV_WARNING, f"Param index {msg.param_index} out of range (0..{len(self.param_defs) - 1})")
                return
            self._send(self._param_value(msg.param_index), link)
            return
        name = _param_name(msg.param_id)
        if name not in self.param_by_name:
            self.statustext(SEV_WARNING, f"Param read: unknown parameter {name!r}")
            return
        self._send(self._param_value(self._param_index[name]), link)

    def _on_PARAM_SET(self, msg, link, now):
        if not self._for_us(msg.target_system, msg.target_component):
            return
        name = _param_name(msg.param_id)
        d = self.param_by_name.get(name)
        if d is None:
            self.statustext(SEV_WARNING, f"Param set refused: unknown parameter {name!r}")
            return
        index = self._param_index[name]
        value = float(msg.param_value)
        reason = None
        if not d.writable:
            reason = f"{name} is read-only"
        elif not math.isfinite(value):
            reason = f"{name} must be finite, not {value}"
        elif not (d.lo <= value <= d.hi):
            reason = f"{name}={value:g} outside [{d.lo:g}, {d.hi:g}] {d.unit}".rstrip()
        elif d.integer and value != round(value):
            reason = f"{name} must be a whole number (a bitmask), not {value:g}"
        elif name == "QL_LOCKSTEP_HZ":
            try:
                check_lockstep_hz(value)
            except ValueError as e:
                reason = str(e)
        if reason is None and d.source.startswith("gains."):
            try:
                gains = gains_from_params({**self.params, name: value})
            except ValueError as e:
                reason = str(e)
            else:
                self.gains = gains
                self.gains_version += 1
        if reason is not None:
            self.statustext(SEV_WARNING, f"Param set refused: {reason}")
        else:
            self.params[name] = value
        # Echo the (new or unchanged) value, as the parameter protocol asks.
        self._send(self._param_value(index), link)

    # -------------------------------------------------- commands

    def _command(self, msg, link, now, cmd, p, frame):
        self.stats.commands += 1
        h = _COMMANDS.get(cmd)
        if h is None:
            self.stats.commands_unsupported += 1
            name = mavlink.enums["MAV_CMD"][cmd].name if cmd in mavlink.enums["MAV_CMD"] else str(cmd)
            self._ack(msg, link, cmd, UNSUPPORTED)
            self.statustext(SEV_INFO, f"Command {name} ({cmd}) unsupported")
            return
        h(self, msg, link, now, p, frame)

    def _cmd_arm_disarm(self, msg, link, now, p, frame):
        cmd = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
        pers = self.pers
        if _as_int(p[0]) not in (0, 1):
            self._ack(msg, link, cmd, DENIED, f"Arm/disarm: param1 must be 1 (arm) or 0 (disarm), not {p[0]}")
            return
        if p[0] == 1:
            reason = self.arming_refusal(now, p[1] in pers.force_arm)
            if reason:
                self._ack(msg, link, cmd, pers.arm_refused_result, reason)
                return
            if not self.armed:
                self._arm(now)
            self._ack(msg, link, cmd, ACCEPTED)
        else:
            if self.armed and not self._state.landed and p[1] not in pers.force_disarm:
                force = int(min(pers.force_disarm))
                self._ack(msg, link, cmd, pers.arm_refused_result,
                          f"Disarming denied: not landed (param2={force} forces it)")
                return
            if self.armed:
                self._disarm("Disarmed by command", SEV_INFO)
            self._ack(msg, link, cmd, ACCEPTED)

    def arming_refusal(self, now: float, force: bool = False) -> str | None:
        """Why arming is refused now (the personality's wording), or None: the pre-arm and arm
        checks of PX4 / ArduCopter, reduced to what this vehicle can fail."""
        s = self._state
        text = self.pers.arm_text
        if s.crash_reason:
            return text("crashed", crash=s.crash_reason)
        if not self.can(Event.ARM):
            return text("mode", mode=self.mode_name)
        if self.mode is Mode.OFFBOARD and not self._offboard_fresh(now):
            return text("offboard_stream")
        if force:
            return None
        if not s.landed:
            return text("not_landed")
        tilt = math.degrees(tilt_rad(s.x[6], s.x[7]))
        limit = self._q("arm_tilt_deg")
        if tilt > limit:
            return text("tilt", tilt=tilt, limit=limit)
        if self.battery_remaining() < 0.10:
            return text("battery", pct=100 * self.battery_remaining())
        return None

    def _arm(self, now):
        self.fire(Event.ARM)
        self.armed = True
        self._armed_at = now
        self._took_off = not self._state.landed
        self._landed_since = now if self._state.landed else None
        # recapture targets with the vehicle as it is now (a pending takeoff keeps its altitude)
        self._enter_mode(self.mode, now, self._takeoff_alt_up)
        self.statustext(SEV_INFO, f"Armed in {self.mode_name}")

    def _disarm(self, text: str, severity: int) -> None:
        self.fire(Event.DISARM)
        self.armed = False
        self.failsafe = False
        self._failsafe_land_at = math.inf
        self.statustext(severity, text)

    def _cmd_set_mode(self, msg, link, now, p, frame):
        want = self.pers.decode_do_set_mode(p)
        if _as_int(p[0]) is None or want is None:
            self._ack(msg, link, mavlink.MAV_CMD_DO_SET_MODE, DENIED,
                      self.pers.do_set_mode_usage_text.format(p0=p[0], p1=p[1]))
            return
        self._set_mode(msg, link, now, _as_int(p[0]), want, mavlink.MAV_CMD_DO_SET_MODE)

    def _set_mode(self, msg, link, now, base_mode, want, ack_command):
        """`want`: the Mode the personality decoded, or its ModeRefusal."""
        if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self._ack(msg, link, ack_command, DENIED, self.pers.no_custom_flag_text)
            return
        if isinstance(want, ModeRefusal):
            self._ack(msg, link, ack_command, want.result, want.text)
            return
        reason = self.mode_refusal(want, now)
        if reason:
            self._ack(msg, link, ack_command, self.pers.mode_refused_result,
                      self.pers.mode_refused_text(want, reason))
            return
        self.request_mode(want, now)
        self._ack(msg, link, ack_command, ACCEPTED)

    def mode_refusal(self, want: Mode, now: float) -> str | None:
        s = self._state
        if s.crash_reason and want not in (Mode.HOLD, self.pers.boot_mode):
            return "crashed"
        if want is Mode.OFFBOARD and not self._offboard_fresh(now):
            return "no setpoints (stream one at > 2 Hz first)"
        if want is Mode.RTL and s.landed:
            return "landed"
        if want is Mode.STABILIZE and self.armed and not s.landed:
            # ArduCopter would take the pilot's throttle: this vehicle has no RC, so it would fall
            return "no RC input: the bundled vehicle has no pilot throttle in flight"
        return None

    def request_mode(self, want: Mode, now: float, takeoff_alt_up: float = NAN) -> None:
        """A user's mode change (already checked): clears the failsafe. Asking for the mode the
        vehicle shows already changes nothing (ArduPilot: GUIDED during GUIDED's takeoff)."""
        self.failsafe = False
        self._failsafe_land_at = math.inf
        if want is not Mode.TAKEOFF and self.pers.custom_mode(want) == self.custom_mode:
            return
        shown = self.mode_name
        self.fire(REQUEST_EVENT[want])
        self._enter_mode(want, now, takeoff_alt_up)
        if self.mode_name != shown:
            self.statustext(SEV_INFO, f"Mode {self.mode_name}")
        elif want is Mode.TAKEOFF:  # ArduPilot: GUIDED's takeoff
            self.statustext(SEV_INFO, f"Takeoff: climbing to {self._takeoff_alt_up:.1f} m above home")

    def _enter_mode(self, mode: Mode, now: float, takeoff_alt_up: float = NAN) -> None:
        x = self._state.x
        landed = self._state.landed
        self._target_yaw = x[8]
        self._ramp = None
        if mode in (Mode.HOLD, Mode.GUIDED):
            self._hold_on_ground = landed
            self._target = _braking_point(x, self.gains)
            self._guided_tracking = False
        elif mode is Mode.GUIDED_NOGPS:
            # ArduCopter angle_control_start: level, zero climb rate, until a setpoint comes
            self._guided_tracking = True
            self._offboard_demand = None
            self._guided_timed_out = False
            self._level_yaw = x[8]
        elif mode is Mode.TAKEOFF:
            # NWU z is height above home
            alt = takeoff_alt_up if math.isfinite(takeoff_alt_up) else self._q("default_takeoff_alt_m")
            self._takeoff_alt_up = alt
            self._target = (x[0], x[1], alt)
        elif mode in (Mode.LAND, Mode.RTL_LAND):
            bp = _braking_point(x, self.gains)
            self._target = (bp[0], bp[1], NAN)
        elif mode is Mode.RTL:
            self._rtl_phase = "climb"
            self._goto(now, (x[0], x[1], x[2]), (x[0], x[1], max(x[2], self._q("rtl_alt_m"))))

    def _cmd_takeoff(self, msg, link, now, p, frame):
        cmd = mavlink.MAV_CMD_NAV_TAKEOFF
        alt = p[6]
        home = self.cfg.home.alt_m
        up = NAN
        if self.pers.takeoff_alt_relative:
            # ArduCopter: param7 above home; only armed, landed and in GUIDED (do_user_takeoff)
            s = self._state
            why = None
            if not self.armed:
                why = "not armed (arm in GUIDED first)"
            elif self.mode is not Mode.GUIDED:
                why = f"{self.mode_name} has no user takeoff (use GUIDED)"
            elif not s.landed:
                why = "already flying"
            elif not (math.isfinite(alt) and alt >= 0.5):
                why = f"altitude {alt} m above home must be at least 0.5 m"
            if why:
                self._ack(msg, link, cmd, FAILED, f"Takeoff failed: {why}")
                return
            up = alt
        elif not math.isnan(alt):  # NaN: MIS_TAKEOFF_ALT; infinite or beyond pos_max_m: refused
            up = alt - home
            if not (math.isfinite(up) and up <= self.cfg.limits.pos_max_m):
                self._ack(msg, link, cmd, DENIED, f"Takeoff denied: altitude {alt:g} m AMSL is absurd "
                          f"(at most {self.cfg.limits.pos_max_m:g} m above home)")
                return
            if up < 0.5:
                self._ack(msg, link, cmd, DENIED, f"Takeoff denied: altitude {alt:.1f} m AMSL is "
                          f"less than 0.5 m above home ({home:.1f} m AMSL)")
                return
        reason = self.mode_refusal(Mode.TAKEOFF, now)
        if reason:
            self._ack(msg, link, cmd, TEMP_REJECTED, f"Takeoff denied: {reason}")
            return
        self.request_mode(Mode.TAKEOFF, now, up)
        self._ack(msg, link, cmd, ACCEPTED)

    def _cmd_land(self, msg, link, now, p, frame):
        self.request_mode(Mode.LAND, now)
        self._ack(msg, link, mavlink.MAV_CMD_NAV_LAND, ACCEPTED)

    def _cmd_rtl(self, msg, link, now, p, frame):
        reason = self.mode_refusal(Mode.RTL, now)
        if reason:
            self._ack(msg, link, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, TEMP_REJECTED, f"RTL denied: {reason}")
            return
        self.request_mode(Mode.RTL, now)
        self._ack(msg, link, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, ACCEPTED)

    def _cmd_reposition(self, msg, link, now, p, frame):
        """MAV_CMD_DO_REPOSITION: hold at a new point (QGC "go to", MAVSDK goto_location); PX4
        flies there in Hold, ArduCopter in GUIDED."""
        cmd = mavlink.MAV_CMD_DO_REPOSITION
        if not self.armed or self._state.landed:
            self._ack(msg, link, cmd, TEMP_REJECTED, "Reposition denied: not flying")
            return
        lat, lon, alt = p[4], p[5], p[6]
        if frame is not None:  # COMMAND_INT: degE7 in x, y
            unset = (0, 0x7FFFFFFF)
            lat = NAN if lat in unset else lat * 1e-7
            lon = NAN if lon in unset else lon * 1e-7
        x = self._state.x
        n, w, up = x[0], x[1], x[2]
        if math.isfinite(lat) and math.isfinite(lon):
            if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                self._ack(msg, link, cmd, DENIED, "Reposition denied: latitude/longitude out of range")
                return
            n, e = global_to_local(lat, lon, self.cfg.home.lat_deg, self.cfg.home.lon_deg)
            w = -e
        if math.isfinite(alt):
            if frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
                up = alt
            else:
                up = alt - self.cfg.home.alt_m
        if math.hypot(n - x[0], w - x[1]) > self.cfg.limits.pos_max_m or up < 0.5:
            self._ack(msg, link, cmd, DENIED, "Reposition denied: target too far or below 0.5 m")
            return
        where = self.pers.reposition_mode  # PX4: Hold; ArduPilot: GUIDED
        if self.mode is not where:
            self.request_mode(where, now)
        if self.can(Event.SETPOINT_TAKES_OVER):  # ArduPilot: a new GUIDED target ends its takeoff
            self.fire(Event.SETPOINT_TAKES_OVER)
        self._guided_tracking = False
        self.failsafe = False
        self._failsafe_land_at = math.inf
        self._hold_on_ground = False
        self._goto(now, (x[0], x[1], x[2]), (n, w, up))
        if math.isfinite(p[3]):
            self._target_yaw = frames.euler_ned_to_nwu((0.0, 0.0, math.radians(p[3])))[2]
        self._ack(msg, link, cmd, ACCEPTED)

    def _cmd_set_message_interval(self, msg, link, now, p, frame):
        cmd = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
        mid, interval_us = _as_int(p[0]), p[1]
        name = _STREAM_IDS.get(mid)
        if name is None:
            self._ack(msg, link, cmd, UNSUPPORTED, None)
            self.statustext(SEV_INFO, f"Message {mid} cannot be streamed")
            return
        if not math.isfinite(interval_us):
            self._ack(msg, link, cmd, DENIED, "SET_MESSAGE_INTERVAL: non-finite interval")
            return
        st = self._streams[link]
        if interval_us == 0:
            period = self._default_period(link, name)
        elif interval_us < 0:
            period = None
        else:
            period = interval_us * 1e-6
            if period < 1.0 / CONTROL_RATE_HZ - 1e-9:
                self._ack(msg, link, cmd, DENIED, f"SET_MESSAGE_INTERVAL: {name} faster than "
                          f"{CONTROL_RATE_HZ:.0f} Hz is not possible")
                return
        st[name] = [period, now]
        self._ack(msg, link, cmd, ACCEPTED)

    def _cmd_get_message_interval(self, msg, link, now, p, frame):
        mid = _as_int(p[0])
        name = _STREAM_IDS.get(mid)
        if name is None:
            interval = 0  # "not available"
        else:
            period = self._streams[link][name][0]
            interval = -1 if period is None else int(round(period * 1e6))
        self._ack(msg, link, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, ACCEPTED)
        self._send(mavlink.MAVLink_message_interval_message(mid or 0, interval), link)

    def _cmd_request_message(self, msg, link, now, p, frame):
        mid = _as_int(p[0])
        name = _STREAM_IDS.get(mid) or _ONE_SHOT_EXTRA.get(mid)
        if name is None:
            self._ack(msg, link, mavlink.MAV_CMD_REQUEST_MESSAGE, UNSUPPORTED)
            return
        self._ack(msg, link, mavlink.MAV_CMD_REQUEST_MESSAGE, ACCEPTED)
        self._send(self._encode(name, now, _NedView.of(self._state)), link)

    def _cmd_request_autopilot_version(self, msg, link, now, p, frame):
        self._ack(msg, link, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, ACCEPTED)
        self._send(self._encode("AUTOPILOT_VERSION", now, None), link)

    def _cmd_get_home(self, msg, link, now, p, frame):
        self._ack(msg, link, mavlink.MAV_CMD_GET_HOME_POSITION, ACCEPTED)
        self._send(self._encode("HOME_POSITION", now, None), link)

    def _cmd_reboot(self, msg, link, now, p, frame):
        cmd = mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN
        if _as_int(p[0]) != 1:
            self._ack(msg, link, cmd, UNSUPPORTED, None)
            self.statustext(SEV_INFO, "Only autopilot reboot (param1=1) is supported")
            return
        if self.armed:
            self._ack(msg, link, cmd, TEMP_REJECTED, "Reboot denied: vehicle is armed")
            return
        self._ack(msg, link, cmd, ACCEPTED)
        self.statustext(SEV_INFO, "Rebooting: vehicle back at home, at rest")
        self.reboot_requested = True

    # -------------------------------------------------- setpoints

    def _on_SET_ATTITUDE_TARGET(self, msg, link, now):
        if self._for_us(msg.target_system, msg.target_component):
            self._setpoint(now, self._parse_attitude_target, msg)

    def _on_SET_POSITION_TARGET_LOCAL_NED(self, msg, link, now):
        if self._for_us(msg.target_system, msg.target_component):
            self._setpoint(now, self._parse_position_target, msg)

    def _on_SET_ACTUATOR_CONTROL_TARGET(self, msg, link, now):
        if self._for_us(msg.target_system, msg.target_component):
            self._setpoint(now, self._parse_actuator_target, msg)

    def _setpoint(self, now, parse, msg):
        try:
            self._check_setpoint_mode(msg.get_type())
            demand = parse(msg)
        except SetpointRejected as e:
            self.stats.setpoints_rejected += 1
            if e.once:
                if str(e) not in self._said_once:
                    self._said_once.add(str(e))
                    self.statustext(SEV_INFO, f"Setpoint rejected: {e} (said once)")
                return
            if now - self._reject_text_t >= REJECT_TEXT_INTERVAL_S:
                more = f" (+{self._reject_suppressed} more)" if self._reject_suppressed else ""
                self.statustext(SEV_WARNING, f"Setpoint rejected: {e}{more}; "
                                f"{self.stats.setpoints_rejected} so far")
                self._reject_text_t = now
                self._reject_suppressed = 0
            else:
                self._reject_suppressed += 1
            return
        self.stats.setpoints_accepted += 1
        self._last_sp_t = now
        self._offboard_demand = demand
        if self.can(Event.SETPOINT_TAKES_OVER):  # ArduPilot: GUIDED's takeoff gives way to it
            self.fire(Event.SETPOINT_TAKES_OVER)
        if self.mode in (Mode.GUIDED, Mode.GUIDED_NOGPS):
            self._guided_tracking = True
            self._guided_timed_out = False

    def _check_setpoint_mode(self, kind: str) -> None:
        """ArduPilot takes GUIDED setpoints in its GUIDED modes only (PX4: in every mode)."""
        pers = self.pers
        if pers.accepts_setpoint(kind, self.mode):
            return
        modes = sorted({pers.mode_name(m) for m in pers.setpoint_modes[kind]})
        if not modes:  # ArduPilot ignores it silently; in lockstep it still advances the clock
            raise SetpointRejected(f"{kind} is not an input of {pers.title}", once=True)
        raise SetpointRejected(f"{kind} ignored in {self.mode_name}: {pers.title} accepts it in "
                               f"{' and '.join(modes)} only")

    def _parse_attitude_target(self, m):
        mask = m.type_mask
        if mask & ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET:
            raise SetpointRejected("SET_ATTITUDE_TARGET thrust_body unsupported (use thrust)")
        if mask & mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE:
            raise SetpointRejected("SET_ATTITUDE_TARGET without thrust unsupported")
        t = m.thrust
        if not (math.isfinite(t) and 0.0 <= t <= 1.0):
            raise SetpointRejected(f"thrust {t} outside [0, 1]")
        rate_bits = mask & 7
        lim = self.params["QL_SP_RATE_MAX"]
        if mask & mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
            if rate_bits:
                raise SetpointRejected(f"type_mask {mask}: rates-only setpoint must give all three rates")
            r = (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate)
            _check_vec("body rate", r, lim, "rad/s")
            thrust, climb = self.pers.thrust_meaning(t, self.params)
            return inner.RateDemand(frames.frd_to_flu(r), thrust, climb, self._boost(thrust))
        q = tuple(m.q)
        if not all(math.isfinite(c) for c in q):
            raise SetpointRejected("non-finite attitude quaternion")
        n = math.sqrt(sum(c * c for c in q))
        if abs(n - 1.0) > self.cfg.limits.quat_norm_tol:
            raise SetpointRejected(f"attitude quaternion norm {n:.3f} is not 1")
        q = tuple(c / n for c in q)
        yaw_ff = 0.0
        if not rate_bits & mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE:
            _check_vec("yaw rate", (m.body_yaw_rate,), lim, "rad/s")
            yaw_ff = frames.ned_to_nwu((0.0, 0.0, m.body_yaw_rate))[2]
        thrust, climb = self.pers.thrust_meaning(t, self.params)
        return inner.AttitudeDemand(frames.quat_ned_to_nwu(q), thrust, yaw_ff, climb, self._boost(thrust))

    def _boost(self, thrust: float) -> bool:
        return math.isfinite(thrust) and self.pers.thrust_angle_boost(self.params)

    def _parse_position_target(self, m):
        if m.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
            raise SetpointRejected(f"SET_POSITION_TARGET_LOCAL_NED frame {m.coordinate_frame} unsupported "
                                   f"(use MAV_FRAME_LOCAL_NED = 1)")
        mask = m.type_mask
        if mask & mavlink.POSITION_TARGET_TYPEMASK_FORCE_SET:
            raise SetpointRejected("force setpoints unsupported")
        lim = self.cfg.limits
        groups = []
        for bit0, vals, name, mx in ((1, (m.x, m.y, m.z), "position", lim.pos_max_m),
                                     (8, (m.vx, m.vy, m.vz), "velocity", lim.vel_max_m_s),
                                     (64, (m.afx, m.afy, m.afz), "acceleration", lim.acc_max_m_s2)):
            g = []
            for k in range(3):
                if mask & (bit0 << k):
                    g.append(NAN)
                else:
                    v = vals[k]
                    if not (math.isfinite(v) and abs(v) <= mx):
                        raise SetpointRejected(f"{name}[{'xyz'[k]}] = {v} (limit {mx:g})")
                    g.append(v)
            groups.append(tuple(g))
        for k in range(3):
            if all(math.isnan(g[k]) for g in groups):
                raise SetpointRejected(f"type_mask {mask}: axis {'xyz'[k]} has no position, velocity or acceleration")
        yaw = yaw_rate = NAN
        if not mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE:
            if not (math.isfinite(m.yaw) and abs(m.yaw) <= 2.0 * math.pi):
                raise SetpointRejected(f"yaw {m.yaw} outside [-2 pi, 2 pi]")
            yaw = frames.euler_ned_to_nwu((0.0, 0.0, m.yaw))[2]
        if not mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE:
            _check_vec("yaw rate", (m.yaw_rate,), self.params["QL_SP_RATE_MAX"], "rad/s")
            yaw_rate = frames.ned_to_nwu((0.0, 0.0, m.yaw_rate))[2]
        pos, vel, acc = (frames.ned_to_nwu(g) for g in groups)
        return inner.PositionDemand(pos, vel, acc, yaw, yaw_rate)

    def _parse_actuator_target(self, m):
        if m.group_mlx != 0:
            raise SetpointRejected(f"actuator control group {m.group_mlx} unsupported (use group 0)")
        c = tuple(m.controls)
        _check_vec("actuator controls[0..2]", c[:3], 1.0, "")
        if not (math.isfinite(c[3]) and 0.0 <= c[3] <= 1.0):
            raise SetpointRejected(f"actuator controls[3] (thrust) {c[3]} outside [0, 1]")
        return inner.TorqueDemand(frames.frd_to_flu(c[:3]), c[3])

    def _offboard_fresh(self, now: float) -> bool:
        return now - self._last_sp_t <= self.cfg.failsafe.offboard_entry_fresh_s

    # ------------------------------------------------------------------ time

    def tick(self, now: float, state: VehicleState):
        """Mode logic and failsafes at the control rate. Returns the demand for the inner
        loops, or None when the motors must be off."""
        dt = 0.0 if self._last_tick is None else max(0.0, now - self._last_tick)
        self._last_tick = now
        self._state = state
        self._battery(dt, state)
        if state.crash_reason and not self._crash_reported:
            self._crash_reported = True
            if self.armed:
                self._disarm(f"Crash: {state.crash_reason}; disarmed", SEV_CRITICAL)
            else:
                self.statustext(SEV_CRITICAL, f"Crash: {state.crash_reason}")
            if self.mode is not self.pers.boot_mode:
                self.fire(REQUEST_EVENT[self.pers.boot_mode])
            self._hold_on_ground = True
        if not self.armed:
            return None
        # land detector (the physics' ground contact) and auto-disarm
        if state.landed:
            if self._landed_since is None:
                self._landed_since = now
        else:
            self._landed_since = None
            self._took_off = True
        if self._landed_since is not None:
            delay = self.pers.auto_disarm_after_s(self.mode, self._took_off, self.params)
            since = self._landed_since if self._took_off else self._armed_at
            if delay is not None and now - since >= delay:
                self._disarm("Landing detected: auto-disarmed" if self._took_off
                             else f"Auto-disarmed: no takeoff within {delay:g} s of arming", SEV_INFO)
                return None
        # PX4 offboard loss -> hold -> land
        if self.mode is Mode.OFFBOARD and now - self._last_sp_t > self.params["COM_OF_LOSS_T"]:
            self.fire(Event.OFFBOARD_LOST)
            self.failsafe = True
            self._enter_mode(Mode.HOLD, now)
            delay = self.params["QL_OF_LAND_T"]
            self._failsafe_land_at = now + delay
            self.statustext(SEV_CRITICAL, f"Failsafe: offboard setpoints lost for > "
                            f"{self.params['COM_OF_LOSS_T']:g} s: Hold, landing in {delay:g} s")
        if self.failsafe and self.mode is Mode.HOLD and now >= self._failsafe_land_at:
            self.fire(Event.FAILSAFE_LAND)
            self._failsafe_land_at = math.inf
            self._enter_mode(Mode.LAND, now)
            self.statustext(SEV_CRITICAL, "Failsafe: landing")
        return self._demand(now, state)

    def _demand(self, now: float, s: VehicleState):
        x = s.x
        m = self.mode
        if m is Mode.OFFBOARD:
            return self._offboard_demand
        if m is Mode.STABILIZE:
            return inner.IdleDemand()  # no RC: throttle at zero (flight into STABILIZE is refused)
        if m in (Mode.GUIDED, Mode.GUIDED_NOGPS) and self._guided_tracking:
            return self._guided_demand(now, s)
        if m in (Mode.HOLD, Mode.GUIDED):
            if self._hold_on_ground and s.landed:
                return inner.IdleDemand()
            self._hold_on_ground = False
            return self._hold_demand(now)
        if m is Mode.TAKEOFF:
            if abs(x[2] - self._takeoff_alt_up) <= self.cfg.flight.takeoff_accept_m and not s.landed:
                self.fire(Event.TAKEOFF_DONE)
                self._hold_on_ground = False
                self._target = (self._target[0], self._target[1], self._takeoff_alt_up)
                then = "Hold" if self.mode is Mode.HOLD else f"holding in {self.mode_name}"
                self.statustext(SEV_INFO, f"Takeoff done at {x[2]:.1f} m: {then}")
                return inner.PositionDemand(pos_nwu_m=self._target, yaw_rad=self._target_yaw)
            return inner.PositionDemand(pos_nwu_m=self._target, yaw_rad=self._target_yaw,
                                        vel_up_max_m_s=self._q("takeoff_speed_m_s"))
        if m in (Mode.LAND, Mode.RTL_LAND):
            if s.landed:
                return inner.IdleDemand()
            v = self._q("land_speed_m_s")
            return inner.PositionDemand(pos_nwu_m=self._target, vel_nwu_m_s=(NAN, NAN, -v),
                                        yaw_rad=self._target_yaw, vel_dn_max_m_s=v)
        # RTL: climb, return at altitude, then land
        alt = self._target[2]
        if self._rtl_phase == "climb" and x[2] >= alt - 0.3:
            self._rtl_phase = "return"
            self._goto(now, (x[0], x[1], x[2]), (0.0, 0.0, alt))
            self.statustext(SEV_INFO, "RTL: returning home")
        if (self._rtl_phase == "return" and self._ramp is None and math.hypot(x[0], x[1]) < 0.3
                and math.hypot(x[3], x[4]) < 0.3):
            self.fire(Event.RTL_HOME)  # PX4: AUTO.LAND; ArduPilot: RTL's own final descent
            self._enter_mode(self.mode, now)
            self._target = (0.0, 0.0, NAN)  # land on home, not where the braking would end
            self.statustext(SEV_INFO, "RTL: home reached, landing")
            return self._demand(now, s)
        return self._hold_demand(now)

    def _guided_demand(self, now: float, s: VehicleState):
        """ArduCopter GUIDED / GUIDED_NOGPS tracking a setpoint. Attitude and rate setpoints
        time out after GUID_TIMEOUT to level with zero climb rate (mode_guided.cpp
        angle_control_run); velocity and acceleration targets time out to a stop; position
        targets persist. On the ground only a climb (or thrust) above zero spools up."""
        d = self._offboard_demand
        stale = d is not None and now - self._last_sp_t > self._q("setpoint_timeout_s")
        if stale and isinstance(d, inner.PositionDemand):
            if all(math.isnan(v) for v in d.vel_nwu_m_s + d.acc_nwu_m_s2):
                return d
            self._guided_tracking = False
            self._enter_mode(Mode.GUIDED, now)
            self.statustext(SEV_WARNING, f"GUIDED: no setpoint for {self._q('setpoint_timeout_s'):g} s "
                            f"(GUID_TIMEOUT): stopping")
            return self._demand(now, s)
        if d is None or stale:
            if stale and not self._guided_timed_out:
                self._guided_timed_out = True
                self._level_yaw = s.x[8]
                self.statustext(SEV_WARNING, f"GUIDED: no setpoint for {self._q('setpoint_timeout_s'):g} s "
                                f"(GUID_TIMEOUT): levelling, holding altitude")
            d = inner.AttitudeDemand(frames.euler_to_quat((0.0, 0.0, self._level_yaw)), NAN, 0.0, 0.0)
        if s.landed and isinstance(d, (inner.RateDemand, inner.AttitudeDemand)):
            up = d.climb_up_m_s if math.isfinite(d.climb_up_m_s) else d.thrust_norm
            if not up > 0.0:
                return inner.IdleDemand()
        return d

    def _goto(self, now: float, start, target) -> None:
        """Fly a straight line to `target` (NWU) on a trapezoidal speed profile, as PX4's AUTO
        modes smooth their setpoints (offboard setpoints are not smoothed, as in PX4); the
        speeds are the personality's (MPC_XY_VEL_MAX ... / WPNAV_SPEED ...)."""
        q = self._q
        self._target = target
        self._ramp = Ramp.between(start, target, now, q("goto_xy_m_s"), q("goto_up_m_s"),
                                  q("goto_dn_m_s"), q("goto_acc_m_s2"))

    def _hold_demand(self, now: float):
        if self._ramp is not None:
            pos, vel, acc = self._ramp.at(now)
            if self._ramp.done(now):
                self._ramp = None
            return inner.PositionDemand(pos_nwu_m=pos, vel_nwu_m_s=vel, acc_nwu_m_s2=acc,
                                        yaw_rad=self._target_yaw)
        return inner.PositionDemand(pos_nwu_m=self._target, yaw_rad=self._target_yaw)

    # ------------------------------------------------------------------ battery

    def _battery(self, dt: float, s: VehicleState) -> None:
        b = self.cfg.battery
        amps = (b.idle_current_a + (b.full_thrust_current_a - b.idle_current_a) * s.thrust_norm
                if self.armed else 0.1)
        self._amps = amps
        self._consumed_mah += amps * dt / 3.6

    def battery_remaining(self) -> float:
        return max(0.0, 1.0 - self._consumed_mah / self.cfg.battery.capacity_mah)

    def _battery_volts(self) -> float:
        b = self.cfg.battery
        return b.cells * (b.cell_empty_v + (b.cell_full_v - b.cell_empty_v) * self.battery_remaining())

    # ------------------------------------------------------------------ telemetry

    def _default_period(self, link: str, name: str):
        hz = self.cfg.rates.get(link, {}).get(name, 0.0)
        return 1.0 / hz if hz > 0.0 else None

    def _default_streams(self, link: str) -> dict:
        return {name: [self._default_period(link, name), 0.0] for name in STREAM_NAMES}

    def stream_rate_hz(self, link: str, name: str) -> float:
        period = self._streams[link][name][0]
        return 0.0 if period is None else 1.0 / period

    def telemetry(self, now: float, state: VehicleState, force_link: str | None = None,
                  force=()) -> None:
        """Queue every stream message due at `now` on every link (at most one of each per
        call), plus the `force`d ones on `force_link` (lockstep's ATTITUDE and LOCAL_POSITION_NED)."""
        self._state = state
        ned = None
        eps = 1e-9
        for link, streams in self._streams.items():
            for name, st in streams.items():
                period = st[0]
                due = period is not None and now + eps >= st[1]
                if due:
                    st[1] += period
                    if st[1] <= now:
                        st[1] = now + period  # late (or just enabled): no burst
                elif not (link == force_link and name in force):
                    continue
                if ned is None:
                    ned = _NedView.of(state)
                self._send(self._encode(name, now, ned), link)

    def _encode(self, name: str, now: float, ned: _NedView | None):
        s = self._state
        t_ms = int(now * 1000.0) & 0xFFFFFFFF
        t_us = int(now * 1e6)
        home = self.cfg.home
        if name == "HEARTBEAT":
            base = self.pers.base_mode_flags(self.mode)
            if self.armed:
                base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            if s.crash_reason:
                status = mavlink.MAV_STATE_EMERGENCY
            elif self.failsafe:
                status = mavlink.MAV_STATE_CRITICAL
            else:
                status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
            return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, self.pers.mav_autopilot,
                                                     base, self.custom_mode, status, 3)
        if name == "AUTOPILOT_VERSION":
            return mavlink.MAVLink_autopilot_version_message(
                self.pers.capabilities, self.pers.flight_sw_version, 0, 0, 0, list(b"quadlink"), [0] * 8, [0] * 8, 0, 0,
                0x51_4C_00_00_00_00_00_00 | self.sysid)
        if name == "HOME_POSITION":
            return mavlink.MAVLink_home_position_message(
                round(home.lat_deg * 1e7), round(home.lon_deg * 1e7), round(home.alt_m * 1000.0),
                0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, t_us)
        if name == "SYSTEM_TIME":
            return mavlink.MAVLink_system_time_message(int((self.unix_t0 + now) * 1e6), t_ms)
        if name == "SYS_STATUS":
            health = _SENSORS
            if self.arming_refusal(now) is not None and not self.armed:
                health &= ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
            if s.crash_reason:
                health &= ~mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
            return mavlink.MAVLink_sys_status_message(
                _SENSORS, _SENSORS, health, 0, int(self._battery_volts() * 1000.0),
                int(self._amps * 100.0), int(100 * self.battery_remaining()),
                0, 0, min(self.stats.setpoints_rejected, 65535), 0, 0, 0)
        if name == "BATTERY_STATUS":
            b = self.cfg.battery
            cell_mv = int(1000.0 * self._battery_volts() / b.cells)
            volts = [cell_mv] * b.cells + [65535] * (10 - b.cells)
            return mavlink.MAVLink_battery_status_message(
                0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767, volts,
                int(self._amps * 100.0), int(self._consumed_mah), -1,
                int(100 * self.battery_remaining()))
        if name == "EXTENDED_SYS_STATE":
            if s.landed:
                ls = mavlink.MAV_LANDED_STATE_ON_GROUND
            elif self.mode is Mode.TAKEOFF and self.armed:
                ls = mavlink.MAV_LANDED_STATE_TAKEOFF
            elif self.mode in self.pers.landing_modes and self.armed:
                ls = mavlink.MAV_LANDED_STATE_LANDING
            else:
                ls = mavlink.MAV_LANDED_STATE_IN_AIR
            return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, ls)
        if name == "ATTITUDE_TARGET":
            st = s.inner_status
            if not self.armed or not st.rates_tracked:
                mask = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE | 7
            elif not st.attitude_tracked:
                mask = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
            else:
                mask = 0
            q = frames.quat_nwu_to_ned(st.q_sp_nwu) if mask == 0 else ned.q
            r = frames.flu_to_frd(st.rate_sp_flu_rad_s)
            return mavlink.MAVLink_attitude_target_message(t_ms, mask, list(q), r[0], r[1], r[2],
                                                           st.thrust_norm if self.armed else 0.0)
        pos, vel, e = ned.pos, ned.vel, ned.euler
        if name == "ATTITUDE":
            r = ned.rate_frd
            return mavlink.MAVLink_attitude_message(t_ms, e[0], e[1], e[2], r[0], r[1], r[2])
        if name == "ATTITUDE_QUATERNION":
            r = ned.rate_frd
            q = ned.q
            return mavlink.MAVLink_attitude_quaternion_message(t_ms, q[0], q[1], q[2], q[3], r[0], r[1], r[2],
                                                               [0.0, 0.0, 0.0, 0.0])
        if name == "LOCAL_POSITION_NED":
            return mavlink.MAVLink_local_position_ned_message(t_ms, pos[0], pos[1], pos[2],
                                                              vel[0], vel[1], vel[2])
        lat, lon = local_to_global(pos[0], pos[1], home.lat_deg, home.lon_deg)
        alt_amsl = home.alt_m - pos[2]
        hdg_deg = math.degrees(e[2]) % 360.0
        gs = math.hypot(vel[0], vel[1])
        if name == "GLOBAL_POSITION_INT":
            return mavlink.MAVLink_global_position_int_message(
                t_ms, round(lat * 1e7), round(lon * 1e7), round(alt_amsl * 1000.0), round(-pos[2] * 1000.0),
                _i16(vel[0] * 100.0), _i16(vel[1] * 100.0), _i16(vel[2] * 100.0), int(hdg_deg * 100.0) % 36000)
        if name == "GPS_RAW_INT":
            cog = int(math.degrees(math.atan2(vel[1], vel[0])) % 360.0 * 100.0) % 36000 if gs > 0.1 else 65535
            return mavlink.MAVLink_gps_raw_int_message(
                t_us, mavlink.GPS_FIX_TYPE_3D_FIX, round(lat * 1e7), round(lon * 1e7), round(alt_amsl * 1000.0),
                80, 120, int(gs * 100.0), cog, 12, round(alt_amsl * 1000.0), 500, 800, 200, 0, 0)
        if name == "ALTITUDE":
            up = -pos[2]
            return mavlink.MAVLink_altitude_message(t_us, alt_amsl, alt_amsl, up, up, up, up)
        if name == "VFR_HUD":
            return mavlink.MAVLink_vfr_hud_message(gs, gs, int(hdg_deg) % 360,
                                                   int(round(100.0 * s.thrust_norm)), alt_amsl, -vel[2])
        raise KeyError(name)

    # ------------------------------------------------------------------ introspection

    def status_line(self) -> str:
        x = self._state.x
        arm = "ARMED" if self.armed else "disarmed"
        fs = " FAILSAFE" if self.failsafe else ""
        crash = f" CRASHED({self._state.crash_reason})" if self._state.crash_reason else ""
        return (f"t={self._state.t_s:8.2f}s {self.mode_name:<12} {arm}{fs}{crash} "
                f"pos_ned=({x[0]:+.2f},{-x[1]:+.2f},{-x[2]:+.2f}) m "
                f"sp ok/rej={self.stats.setpoints_accepted}/{self.stats.setpoints_rejected}")


_COMMANDS = {
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: Autopilot._cmd_arm_disarm,
    mavlink.MAV_CMD_DO_SET_MODE: Autopilot._cmd_set_mode,
    mavlink.MAV_CMD_NAV_TAKEOFF: Autopilot._cmd_takeoff,
    mavlink.MAV_CMD_NAV_LAND: Autopilot._cmd_land,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: Autopilot._cmd_rtl,
    mavlink.MAV_CMD_DO_REPOSITION: Autopilot._cmd_reposition,
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: Autopilot._cmd_set_message_interval,
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: Autopilot._cmd_get_message_interval,
    mavlink.MAV_CMD_REQUEST_MESSAGE: Autopilot._cmd_request_message,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: Autopilot._cmd_request_autopilot_version,
    mavlink.MAV_CMD_GET_HOME_POSITION: Autopilot._cmd_get_home,
    mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: Autopilot._cmd_reboot,
}
SUPPORTED_COMMANDS = frozenset(_COMMANDS)


def _param_name(pid) -> str:
    if isinstance(pid, bytes):
        pid = pid.decode("ascii", "replace")
    return pid.split("\x00", 1)[0].strip()


def _as_int(v) -> int | None:
    """A command parameter that must be a whole number, or None (NaN, inf, fractional)."""
    if not math.isfinite(v) or v != round(v) or abs(v) > 2 ** 31:
        return None
    return int(v)


def _check_vec(what: str, v, limit: float, unit: str) -> None:
    for c in v:
        if not math.isfinite(c):
            raise SetpointRejected(f"non-finite {what} {tuple(v)}")
        if abs(c) > limit:
            raise SetpointRejected(f"{what} {c:g} beyond +-{limit:g} {unit}".rstrip())


def _i16(v: float) -> int:
    return max(-32768, min(32767, int(round(v))))


@dataclass(frozen=True, slots=True)
class Ramp:
    """Position, velocity and acceleration along a straight line from p0 to p1,
    trapezoidal in speed: accelerate at `acc`, cruise at `speed`, decelerate; from t0 [s]."""

    p0: tuple
    p1: tuple
    t0: float
    speed: float
    acc: float
    t_acc: float
    t_cruise: float
    length: float

    @staticmethod
    def between(p0, p1, t0, xy_max, up_max, dn_max, acc) -> "Ramp":
        d = math.dist(p0, p1)
        if d < 1e-6:
            return Ramp(p0, p1, t0, 1.0, acc, 0.0, 0.0, 0.0)
        u = [(b - a) / d for a, b in zip(p0, p1)]
        limits = []
        if math.hypot(u[0], u[1]) > 1e-6:
            limits.append(xy_max / math.hypot(u[0], u[1]))
        if abs(u[2]) > 1e-6:
            limits.append((up_max if u[2] > 0.0 else dn_max) / abs(u[2]))
        v = min(limits)
        t_acc = v / acc
        if acc * t_acc * t_acc > d:  # never reaches cruise: a triangle
            t_acc = math.sqrt(d / acc)
            v = acc * t_acc
        t_cruise = (d - acc * t_acc * t_acc) / v
        return Ramp(tuple(p0), tuple(p1), t0, v, acc, t_acc, t_cruise, d)

    def done(self, t: float) -> bool:
        return t - self.t0 >= 2.0 * self.t_acc + self.t_cruise

    def at(self, t: float):
        if self.length == 0.0 or self.done(t):
            return self.p1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        tau = max(0.0, t - self.t0)
        a, v, ta, tc = self.acc, self.speed, self.t_acc, self.t_cruise
        if tau < ta:
            s, sd, sdd = 0.5 * a * tau * tau, a * tau, a
        elif tau < ta + tc:
            s, sd, sdd = 0.5 * a * ta * ta + v * (tau - ta), v, 0.0
        else:
            r = 2.0 * ta + tc - tau
            s, sd, sdd = self.length - 0.5 * a * r * r, a * r, -a
        d = [b - a0 for a0, b in zip(self.p0, self.p1)]
        L = self.length
        return (tuple(a0 + di * s / L for a0, di in zip(self.p0, d)),
                tuple(di * sd / L for di in d), tuple(di * sdd / L for di in d))


def _braking_point(x, g: inner.InnerGains):
    """Where the position loop, started now, brings the vehicle to rest: target = p + v / P
    makes the initial velocity setpoint equal the current velocity (no jerk back)."""
    def axis(p, v, kp, cap):
        d = v / kp if kp > 0.0 else 0.0
        return p + max(-cap, min(cap, d))
    return (axis(x[0], x[3], g.mpc_xy_p, 10.0), axis(x[1], x[4], g.mpc_xy_p, 10.0),
            max(0.0, axis(x[2], x[5], g.mpc_z_p, 5.0)))
