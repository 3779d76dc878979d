"""The companion's mission as a sans-I/O state machine (the h11 / aioquic pattern, STYLE.md).

`Mission` is fed decoded MAVLink messages and the current time, and returns actions: messages
to send, notices for the operator, and "start / stop flying the trajectory". It owns no socket,
no clock and no controller, so every timeout is tested with a fake clock and the whole
protocol can be paired in memory with a fake autopilot.

Phases and the events that move between them live in one table, `TRANSITIONS`; anything else
raises `IllegalTransition`:

    PREFLIGHT --ready_on_ground--> ARMING --armed--> TAKEOFF --at_altitude--> PRIMING
    PREFLIGHT --ready_in_air--> PRIMING (already flying: skip arm and takeoff)
    PRIMING --primed--> OFFBOARD_REQUEST --offboard--> TRACKING --trajectory_done--> HOLD_REQUEST
    HOLD_REQUEST --holding / hold_failed--> HOLDING / LANDING; HOLDING --hold_done--> LANDING
    LANDING --landed--> DISARMING --disarmed--> DONE   (LANDING --disarmed--> DONE: auto-disarm)
    any airborne phase --abort--> HOLD_REQUEST (or LANDING from HOLDING), so that whatever
    happens (Ctrl-C, refusal, timeout, controller fault) the vehicle is handed to hold and landed.
    any phase --link_lost / took_over / give_up--> DONE.

The protocol contracts it follows (PX4; MAVSDK documents the same): setpoints must already be
streaming before offboard is requested (PRIMING), and the trajectory is anchored at the
vehicle's position and heading at the instant offboard is confirmed.

Everything autopilot-specific (mode numbers, the mode to arm in, how to take off, parameter
names, what thrust means, whether setpoints must stream before the offboard mode) sits in an
autopilot profile: `PX4Profile` and `ArduPilotProfile` (ArduCopter 4.2+: GUIDED is the offboard
mode; SET_ATTITUDE_TARGET's thrust is a climb rate unless GUID_OPTIONS bit 3 is set, which
preflight checks and, with `allow_param_write`, sets and reads back; otherwise the flight
stops before arming with Outcome.NOT_CONFIGURED, naming the parameter). `profile_for` picks one
from the heartbeat.
"""
from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from quadlink.base import frames

# --------------------------------------------------------------------------- outcomes


class Outcome(enum.Enum):
    """How a flight ended, and the process exit status that says so."""

    COMPLETED = (0, "completed: flew the trajectory, held, landed and disarmed")
    NOT_CONFIGURED = (2, "usage or configuration error (for the autopilot: the parameter to set is "
                         "named): nothing was flown")
    LINK_LOST = (4, "aborted: telemetry lost; the autopilot's own failsafe has the vehicle")
    REFUSED = (5, "refused by the autopilot")
    TOOK_OVER = (6, "the autopilot left offboard by itself (failsafe or pilot): it has the vehicle")
    ABORTED = (7, "aborted by the companion (preflight failed, timeout or controller fault); landed")
    INTERRUPTED_UNCONFIRMED = (8, "interrupted twice: left before the landing was confirmed; the autopilot is landing")
    INTERRUPTED = (130, "interrupted (Ctrl-C): handed to hold and landed")

    @property
    def exit_code(self) -> int:
        return self.value[0]

    @property
    def meaning(self) -> str:
        return self.value[1]


# Process exit codes that do not come from a flight's outcome.
EXIT_INTERNAL_ERROR = 1
EXIT_USAGE = 2
EXIT_CONNECT_FAILED = 3

EXIT_CODES = {0: Outcome.COMPLETED.meaning, EXIT_INTERNAL_ERROR: "internal error (a bug: please report the traceback)",
              EXIT_USAGE: "usage or configuration error: nothing was flown",
              EXIT_CONNECT_FAILED: "could not connect: nothing listening, wrong port, or no autopilot heartbeat",
              **{o.exit_code: o.meaning for o in Outcome if o is not Outcome.COMPLETED}}


# --------------------------------------------------------------------------- autopilot profiles


@dataclass(frozen=True)
class PX4Profile:
    """PX4: custom_mode = main_mode << 16 | sub_mode << 24 (px4_custom_mode.h); thrust in
    SET_ATTITUDE_TARGET is normalized collective thrust in [0, 1]; takeoff altitude comes from
    MIS_TAKEOFF_ALT (metres above home) when NAV_TAKEOFF's altitude is NaN."""

    name: str = "PX4"
    hover_thrust_param: str = "MPC_THR_HOVER"
    offboard_loss_param: str = "COM_OF_LOSS_T"
    takeoff_alt_param: str = "MIS_TAKEOFF_ALT"
    thrust_semantics: str = "normalized collective thrust T in [0, 1], F = T * F_max"

    MAIN_NAMES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD",
                  7: "STABILIZED", 8: "RATTITUDE"}
    AUTO_NAMES = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND",
                  8: "FOLLOW_TARGET", 9: "PRECLAND"}
    MAIN_AUTO, MAIN_OFFBOARD = 4, 6
    SUB_TAKEOFF, SUB_LOITER, SUB_LAND = 2, 3, 6

    @staticmethod
    def _split(custom_mode: int) -> tuple[int, int]:
        return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF

    def mode_name(self, hb) -> str:
        main, sub = self._split(hb.custom_mode)
        name = self.MAIN_NAMES.get(main, f"MODE{main}")
        if main == self.MAIN_AUTO:
            name += "." + self.AUTO_NAMES.get(sub, str(sub))
        return name

    def is_offboard(self, hb) -> bool:
        return self._split(hb.custom_mode)[0] == self.MAIN_OFFBOARD

    def is_hold(self, hb) -> bool:
        return self._split(hb.custom_mode) == (self.MAIN_AUTO, self.SUB_LOITER)

    def is_takeoff(self, hb) -> bool:
        return self._split(hb.custom_mode) == (self.MAIN_AUTO, self.SUB_TAKEOFF)

    def _set_mode(self, target, main: int, sub: int = 0):
        return command_long(target, mavlink2.MAV_CMD_DO_SET_MODE,
                            mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)

    def set_offboard(self, target):
        return self._set_mode(target, self.MAIN_OFFBOARD)

    def set_hold(self, target):
        return self._set_mode(target, self.MAIN_AUTO, self.SUB_LOITER)

    def arm(self, target, arm: bool):
        return command_long(target, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0)

    def takeoff_setup(self, target, alt_m: float) -> list:
        """Messages to send once before the takeoff command (PX4: the takeoff altitude)."""
        return [param_set(target, self.takeoff_alt_param, alt_m)]

    def takeoff(self, target, alt_m: float):
        nan = math.nan
        return command_long(target, mavlink2.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, nan, nan, nan, nan)

    def land(self, target):
        nan = math.nan
        return command_long(target, mavlink2.MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0, nan, nan, nan, nan)

    # What differs from ArduPilot (see ArduPilotProfile)
    config_params: tuple = ()  # read in preflight besides the hover-thrust and loss parameters
    # PX4 refuses OFFBOARD without a setpoint stream and leaves it (failsafe) when the stream
    # stops: stream before the request and until Hold is confirmed.
    offboard_needs_stream: bool = True
    torque_setpoints: bool = True  # SET_ACTUATOR_CONTROL_TARGET (the bundled vehicle; PX4 < 1.14)

    def arm_mode(self, target):
        """The mode request to make before arming, or None (PX4 arms in Hold and takes off from it)."""
        return None

    def is_arm_mode(self, hb) -> bool:
        return True

    def thrust_fix(self, params: dict):
        """What must change before SET_ATTITUDE_TARGET's thrust means normalized thrust:
        None (nothing), or a ParamFix. PX4's thrust is always thrust."""
        return None

    def thrust_angle_boost(self, params: dict) -> bool:
        """Whether the autopilot divides the thrust by cos(tilt) before the motors."""
        return False

    def clock_setpoint(self, target):
        """A message that advances a lockstep vehicle's clock without being a setpoint the
        autopilot acts on, or None: PX4 takes neutral setpoints in any mode and tracks them in
        OFFBOARD only, so the neutral setpoint does."""
        return None


PX4 = PX4Profile()


@dataclass(frozen=True, slots=True)
class ParamFix:
    """A parameter the flight needs changed: `wanted` instead of `current` (None: not served)."""

    name: str
    current: float | None
    wanted: float | None  # None: nothing the companion could write would fix it
    message: str


@dataclass(frozen=True)
class ArduPilotProfile:
    """ArduCopter 4.2+: custom_mode = the Copter mode number (ArduCopter/mode.h). GUIDED (4) is
    the offboard mode (GUIDED_NOGPS, 20, counts too), entered before arming because ArduCopter
    takes off only armed in GUIDED (NAV_TAKEOFF, param7 = metres above home); no setpoint
    stream is needed to enter it. SET_ATTITUDE_TARGET's thrust is a climb rate (0.5 holds the
    altitude) unless GUID_OPTIONS bit 3 (8) is set, and then it is divided by cos(tilt) unless
    ATC_ANGLE_BOOST = 0 (GCS_Mavlink.cpp handle_message_set_attitude_target, mode_guided.cpp
    angle_control_run). Setpoints older than GUID_TIMEOUT level the vehicle with zero climb
    rate. Hold is LOITER (5), land is LAND (9): it disarms on touchdown."""

    name: str = "ArduPilot"
    hover_thrust_param: str = "MOT_THST_HOVER"
    offboard_loss_param: str = "GUID_TIMEOUT"
    thrust_semantics: str = ("normalized collective thrust T in [0, 1], F = T * F_max, once "
                             "GUID_OPTIONS bit 3 is set (otherwise ArduCopter reads a climb rate)")
    config_params: tuple = ("GUID_OPTIONS", "ATC_ANGLE_BOOST")
    offboard_needs_stream: bool = False  # GUIDED keeps the last setpoint for GUID_TIMEOUT
    torque_setpoints: bool = False

    MODE_NAMES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER",
                  6: "RTL", 7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP",
                  15: "AUTOTUNE", 16: "POSHOLD", 17: "BRAKE", 18: "THROW", 19: "AVOID_ADSB",
                  20: "GUIDED_NOGPS", 21: "SMART_RTL", 22: "FLOWHOLD", 23: "FOLLOW", 24: "ZIGZAG",
                  25: "SYSTEMID", 26: "AUTOROTATE", 27: "AUTO_RTL", 28: "TURTLE"}
    GUIDED, LOITER, LAND, GUIDED_NOGPS = 4, 5, 9, 20
    THRUST_AS_THRUST = 8  # GUID_OPTIONS bit 3
    # Copters: ArduPlane, Rover and Sub number their modes differently.
    COPTER_TYPES = frozenset({mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_TYPE_HEXAROTOR,
                              mavlink2.MAV_TYPE_OCTOROTOR, mavlink2.MAV_TYPE_TRICOPTER,
                              mavlink2.MAV_TYPE_COAXIAL, mavlink2.MAV_TYPE_HELICOPTER,
                              mavlink2.MAV_TYPE_DODECAROTOR, mavlink2.MAV_TYPE_DECAROTOR})

    def mode_name(self, hb) -> str:
        return self.MODE_NAMES.get(hb.custom_mode, f"MODE{hb.custom_mode}")

    def is_offboard(self, hb) -> bool:
        return hb.custom_mode in (self.GUIDED, self.GUIDED_NOGPS)

    def is_hold(self, hb) -> bool:
        return hb.custom_mode == self.LOITER

    def is_takeoff(self, hb) -> bool:
        # GUIDED's takeoff is not a mode of its own: the heartbeat cannot tell, the landed
        # state (EXTENDED_SYS_STATE: TAKEOFF, then IN_AIR) can.
        return hb.custom_mode == self.GUIDED

    def _set_mode(self, target, number: int):
        return command_long(target, mavlink2.MAV_CMD_DO_SET_MODE,
                            mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number)

    def set_offboard(self, target):
        return self._set_mode(target, self.GUIDED)

    def set_hold(self, target):
        return self._set_mode(target, self.LOITER)

    def arm_mode(self, target):
        return self._set_mode(target, self.GUIDED)

    def is_arm_mode(self, hb) -> bool:
        return hb.custom_mode == self.GUIDED

    def arm(self, target, arm: bool):
        return command_long(target, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0)

    def takeoff_setup(self, target, alt_m: float) -> list:
        return []

    def takeoff(self, target, alt_m: float):
        return command_long(target, mavlink2.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, alt_m)

    def land(self, target):
        return command_long(target, mavlink2.MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def thrust_fix(self, params: dict):
        opts = params.get("GUID_OPTIONS")
        if opts is None:
            return ParamFix("GUID_OPTIONS", None, None,
                            "the autopilot does not serve GUID_OPTIONS: this ArduPilot cannot take "
                            "SET_ATTITUDE_TARGET thrust as thrust (ArduCopter 4.1 or newer can, with "
                            "GUID_OPTIONS bit 3); not flying thrust as a climb rate")
        value = int(round(opts))
        if value & self.THRUST_AS_THRUST:
            return None
        wanted = value | self.THRUST_AS_THRUST
        return ParamFix("GUID_OPTIONS", float(value), float(wanted),
                        f"ArduPilot treats SET_ATTITUDE_TARGET thrust as a climb rate: set GUID_OPTIONS "
                        f"bit 3 (value 8), e.g. param set GUID_OPTIONS {wanted}, or rerun with "
                        f"--allow-param-write")

    def thrust_angle_boost(self, params: dict) -> bool:
        boost = params.get("ATC_ANGLE_BOOST")
        return True if boost is None else boost >= 0.5  # ArduCopter's default is 1

    def clock_setpoint(self, target):
        # ArduPilot has no SET_ACTUATOR_CONTROL_TARGET input: it ignores it. (A neutral
        # SET_ATTITUDE_TARGET would end GUIDED's takeoff, or take over its hold.)
        return mavlink2.MAVLink_set_actuator_control_target_message(
            0, 0, target.sysid, target.compid, [0.0] * 8)


ARDUPILOT = ArduPilotProfile()


def profile_for(autopilot: int, vehicle_type: int | None = None):
    """The profile for a heartbeat's MAV_AUTOPILOT value (and MAV_TYPE: ArduPilot flies
    copters only here). The bundled vehicle says PX4 or ArduPilot as it was started."""
    if autopilot == mavlink2.MAV_AUTOPILOT_PX4:
        return PX4
    if autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA:
        if vehicle_type is not None and vehicle_type not in ArduPilotProfile.COPTER_TYPES:
            e = mavlink2.enums["MAV_TYPE"].get(vehicle_type)
            raise UnsupportedAutopilot(
                f"ArduPilot vehicle type {e.name if e else vehicle_type} is not supported: only "
                f"ArduCopter (a multicopter) is, whose mode numbers the ArduPilot profile knows")
        return ARDUPILOT
    name = mavlink2.enums["MAV_AUTOPILOT"].get(autopilot)
    raise UnsupportedAutopilot(
        f"autopilot {name.name if name else autopilot} is not supported (PX4 and ArduPilot "
        f"(ArduCopter) are)")


class UnsupportedAutopilot(RuntimeError):
    pass


# --------------------------------------------------------------------------- message helpers


@dataclass(frozen=True, slots=True)
class Target:
    sysid: int = 1
    compid: int = 1


def command_long(target: Target, command: int, p1=0.0, p2=0.0, p3=0.0, p4=0.0, p5=0.0, p6=0.0,
                 p7=0.0, confirmation: int = 0):
    return mavlink2.MAVLink_command_long_message(target.sysid, target.compid, command, confirmation,
                                                 p1, p2, p3, p4, p5, p6, p7)


def param_set(target: Target, name: str, value: float):
    return mavlink2.MAVLink_param_set_message(target.sysid, target.compid, name.encode(), float(value),
                                              mavlink2.MAV_PARAM_TYPE_REAL32)


def param_request(target: Target, name: str):
    return mavlink2.MAVLink_param_request_read_message(target.sysid, target.compid, name.encode(), -1)


def message_interval(target: Target, msg_id: int, rate_hz: float):
    return command_long(target, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / rate_hz)


def command_name(cmd: int) -> str:
    e = mavlink2.enums["MAV_CMD"].get(cmd)
    return e.name if e else str(cmd)


def result_name(result: int) -> str:
    e = mavlink2.enums["MAV_RESULT"].get(result)
    return e.name.replace("MAV_RESULT_", "") if e else str(result)


def _param_id(msg) -> str:
    pid = msg.param_id
    if isinstance(pid, bytes):
        pid = pid.decode(errors="replace")
    return pid.rstrip("\x00")


# --------------------------------------------------------------------------- telemetry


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


# --------------------------------------------------------------------------- actions


@dataclass(frozen=True, slots=True)
class Send:
    msg: object


@dataclass(frozen=True, slots=True)
class Notice:
    text: str
    level: str = "info"  # info | warn | error


@dataclass(frozen=True, slots=True)
class StartTrajectory:
    """Begin the trajectory now, anchored at this position and heading (NWU)."""

    t_s: float
    origin_w_m: tuple
    yaw0_rad: float


@dataclass(frozen=True, slots=True)
class StopTrajectory:
    """Freeze the reference where it is (hold that point) until the autopilot takes over."""

    t_s: float


@dataclass(frozen=True, slots=True)
class Finished:
    outcome: Outcome
    reason: str


class SetpointMode(enum.Enum):
    NONE = "none"  # send nothing (in lockstep the loop still sends neutral ones to step time)
    NEUTRAL = "neutral"  # level, zero rates, hover thrust: streaming before offboard starts
    TRACK = "track"  # the controller's output


# --------------------------------------------------------------------------- the state machine


class Phase(enum.Enum):
    PREFLIGHT = "preflight"
    ARMING = "arming"
    TAKEOFF = "takeoff"
    PRIMING = "priming"
    OFFBOARD_REQUEST = "offboard-request"
    TRACKING = "tracking"
    HOLD_REQUEST = "hold-request"
    HOLDING = "holding"
    LANDING = "landing"
    DISARMING = "disarming"
    DONE = "done"


P = Phase
AIRBORNE_ABORT = {P.TAKEOFF: P.HOLD_REQUEST, P.PRIMING: P.HOLD_REQUEST,
                  P.OFFBOARD_REQUEST: P.HOLD_REQUEST, P.TRACKING: P.HOLD_REQUEST,
                  P.HOLD_REQUEST: P.HOLD_REQUEST, P.HOLDING: P.LANDING, P.LANDING: P.LANDING}

TRANSITIONS: dict[tuple[Phase, str], Phase] = {
    (P.PREFLIGHT, "ready_on_ground"): P.ARMING,
    (P.PREFLIGHT, "ready_in_air"): P.PRIMING,
    (P.ARMING, "armed"): P.TAKEOFF,
    (P.TAKEOFF, "at_altitude"): P.PRIMING,
    (P.PRIMING, "primed"): P.OFFBOARD_REQUEST,
    (P.OFFBOARD_REQUEST, "offboard"): P.TRACKING,
    (P.TRACKING, "trajectory_done"): P.HOLD_REQUEST,
    (P.HOLD_REQUEST, "holding"): P.HOLDING,
    (P.HOLD_REQUEST, "hold_failed"): P.LANDING,
    (P.HOLDING, "hold_done"): P.LANDING,
    (P.LANDING, "landed"): P.DISARMING,
    (P.LANDING, "disarmed"): P.DONE,
    (P.DISARMING, "disarmed"): P.DONE,
    (P.DISARMING, "disarm_failed"): P.DONE,
    # aborts: on the ground stop; armed on the ground disarm; in the air hold then land
    (P.PREFLIGHT, "abort"): P.DONE,
    (P.ARMING, "abort"): P.DISARMING,
    (P.DISARMING, "abort"): P.DISARMING,
    **{(ph, "abort"): nxt for ph, nxt in AIRBORNE_ABORT.items()},
    **{(ph, ev): P.DONE for ph in Phase if ph is not P.DONE
       for ev in ("link_lost", "give_up")},
    (P.TRACKING, "took_over"): P.DONE,
    (P.OFFBOARD_REQUEST, "took_over"): P.DONE,
}


class IllegalTransition(RuntimeError):
    """An event that the table does not allow in the current phase (a bug, not a flight event)."""

    def __init__(self, phase: Phase, event: str):
        super().__init__(f"mission event {event!r} is not allowed in phase {phase.value!r}")
        self.phase, self.event = phase, event


TELEMETRY_MAX_HZ = 250.0
_TELEMETRY_ONLY = frozenset({"ATTITUDE", "LOCAL_POSITION_NED"})
# Parameters only the bundled vehicle serves (or, for QL_LOCKSTEP, may serve one day): asked
# for once, without retries, and their absence is not worth a warning.
OPTIONAL_PARAMS = ("QL_LOCKSTEP", "QL_LOCKSTEP_HZ", "QL_MASS_KG", "QL_ROT_MAX", "QL_KP", "QL_CD",
                   "QL_ARM_M")


@dataclass(frozen=True)
class MissionConfig:
    takeoff_alt_m: float = 1.0
    duration_s: float = 30.0  # trajectory time flown in offboard
    hold_s: float = 2.0
    rate_hz: float = 100.0  # setpoint rate: message intervals and the lockstep step
    priming_s: float = 0.5  # stream setpoints this long (and >= priming_min setpoints) first
    priming_min: int = 10
    want_lockstep: bool = True  # use lockstep when the vehicle offers it
    param_retry_s: float = 0.3
    param_attempts: int = 4
    command_retry_s: float = 0.5
    command_attempts: int = 5
    preflight_timeout_s: float = 10.0
    takeoff_timeout_s: float = 20.0
    landing_timeout_s: float = 60.0
    disarm_timeout_s: float = 5.0
    telemetry_fresh_s: float = 0.5  # preflight: telemetry must be newer than this
    # Fallbacks when the autopilot does not serve the parameter (the loop says which was used).
    hover_thrust: float = math.nan
    offboard_loss_s: float = 1.0
    extra_params: tuple = OPTIONAL_PARAMS
    # When True, preflight also waits for `Mission.loop_ready()`: the loop sets itself up
    # (thrust scale, lockstep probe) from the parameters before anything is armed.
    wait_for_loop: bool = False
    # May the companion change the autopilot's parameters the flight depends on (ArduPilot:
    # GUID_OPTIONS bit 3)? Each write is read back before anything is armed.
    allow_param_write: bool = False

    def __post_init__(self):
        for name in ("takeoff_alt_m", "duration_s", "rate_hz"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"{name} must be a positive number, not {v!r}")


@dataclass
class _Pending:
    """A command or parameter request awaiting its answer, resent until answered."""

    key: object
    msg: object
    last_sent: float
    attempts: int = 1


@dataclass
class ParamValue:
    value: float
    source: str  # "autopilot" or "config"


class Mission:
    def __init__(self, profile, config: MissionConfig, vehicle: Target = Target()):
        self.profile = profile
        self.cfg = config
        self.vehicle = vehicle
        self.tel = Telemetry(vehicle)
        self.phase = Phase.PREFLIGHT
        self.phase_t = None
        self.outcome: Outcome | None = None
        self.reason = ""
        self.abort_outcome: Outcome | None = None  # the first reason to abort is the one reported
        self.abort_reason = ""
        self.params: dict[str, ParamValue] = {}
        self.lockstep: bool | None = False  # None: the vehicle may be lockstep, probe it
        self.lockstep_rate_ok = False
        self.history: list[tuple[float, Phase, str, Phase]] = []
        self._started = False
        self._param_pending: dict[str, _Pending] = {}
        self._param_missing: set[str] = set()
        self._cmd: _Pending | None = None  # at most one command in flight
        self._cmd_done: dict[int, int] = {}  # command id -> MAV_RESULT of the last ack
        self._cmd_failed: dict[int, str] = {}  # command id -> why it failed
        self._cmd_unanswered: set[int] = set()  # ... of those, the ones never acknowledged
        self._last_unanswered = False
        self._lockstep_pending = False
        self._fix: ParamFix | None = None  # a parameter write in progress (allow_param_write)
        self._fix_stage = ""  # "set": waiting for the echo, "verify": for the read-back
        self._arm_mode_pending = False
        self._setpoints_sent = 0
        self._first_setpoint_t = None
        self._tracked = False
        self._params_resolved = False
        self._loop_ready = not config.wait_for_loop
        self._phase_hb_count = 0
        self._low_since = None
        self._interrupts = 0
        self._out: list = []

    # ---------------------------------------------------------------- inputs

    @property
    def done(self) -> bool:
        return self.phase is Phase.DONE

    @property
    def setpoints(self) -> SetpointMode:
        ph = self.phase
        if ph in (P.PRIMING, P.OFFBOARD_REQUEST):
            return SetpointMode.NEUTRAL
        if ph is P.TRACKING:
            return SetpointMode.TRACK
        if ph is P.HOLD_REQUEST and self._offboard_now() and self.profile.offboard_needs_stream:
            return SetpointMode.TRACK if self._tracked else SetpointMode.NEUTRAL
        return SetpointMode.NONE

    def handle(self, msg, now: float) -> list:
        """Feed one decoded message from the link."""
        kind = msg.get_type()
        if kind in _TELEMETRY_ONLY:
            # The bulk of the traffic: kept for the next tick, no phase logic per message.
            self.tel.update(msg, now)
            return self._drain()
        if self.tel.update(msg, now):
            if kind == "STATUSTEXT" and self.tel.statustexts[-1][1] <= mavlink2.MAV_SEVERITY_WARNING:
                text = self.tel.statustexts[-1][2]
                # Asking for a parameter that only the bundled vehicle has is expected to fail.
                if not any(f"'{name}'" in text for name in OPTIONAL_PARAMS):
                    self._emit(Notice(f"autopilot: {text}", "warn"))
                # The bundled vehicle says when it has no such parameter (PX4 stays silent):
                # no need to ask again.
                for name in list(self._param_pending):
                    if f"unknown parameter '{name}'" in text and not (self._lockstep_pending and name == "QL_LOCKSTEP_HZ"):
                        del self._param_pending[name]
                        self._param_missing.add(name)
        elif msg.get_srcSystem() == self.vehicle.sysid:
            if kind == "COMMAND_ACK":
                self._on_ack(msg, now)
            elif kind == "PARAM_VALUE":
                self._on_param(msg, now)
        return self._step(now)

    def tick(self, now: float) -> list:
        """Call every loop iteration: resends, timeouts and phase progress."""
        return self._step(now)

    def setpoint_sent(self, now: float) -> None:
        self._setpoints_sent += 1
        if self._first_setpoint_t is None:
            self._first_setpoint_t = now

    def interrupt(self, now: float, what: str = "Ctrl-C") -> list:
        """The operator wants out. First time: hold and land. Second time: leave now."""
        self._interrupts += 1
        if self.done:
            return []
        if self._interrupts == 1:
            self._abort(now, Outcome.INTERRUPTED, f"{what}: handing the vehicle to hold and landing (again to leave at once)")
        else:
            landed = self.tel.landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND or not self.tel.armed
            out = Outcome.INTERRUPTED if landed else Outcome.INTERRUPTED_UNCONFIRMED
            self._finish(now, "give_up", out, f"{what} again: leaving without waiting for the landing")
        return self._step(now)

    def link_lost(self, now: float, detail: str) -> list:
        if self.done:
            return []
        # Best effort, in case only the downlink died: ask for hold then land. No more
        # setpoints: their absence is what triggers the autopilot's offboard-loss failsafe.
        if self.phase not in (P.PREFLIGHT,):
            self._emit(Send(self.profile.set_hold(self.vehicle)))
            self._emit(Send(self.profile.land(self.vehicle)))
        self._finish(now, "link_lost", Outcome.LINK_LOST, detail)
        return self._drain()

    @property
    def params_done(self) -> bool:
        """Every parameter read (or given up on) and the lockstep rate settled."""
        return self._params_resolved and not self._param_pending and not self._lockstep_pending

    def loop_ready(self, now: float) -> list:
        self._loop_ready = True
        return self._step(now)

    def fault(self, now: float, detail: str) -> list:
        """The companion cannot go on flying (e.g. the controller keeps producing non-finite
        output): hand the vehicle to hold and land it."""
        self._abort(now, Outcome.ABORTED, detail)
        return self._step(now)

    # ---------------------------------------------------------------- internals

    def _emit(self, action) -> None:
        self._out.append(action)

    def _drain(self) -> list:
        out, self._out = self._out, []
        return out

    def _go(self, now: float, event: str) -> None:
        nxt = TRANSITIONS.get((self.phase, event))
        if nxt is None:
            raise IllegalTransition(self.phase, event)
        self.history.append((now, self.phase, event, nxt))
        prev = self.phase
        self.phase, self.phase_t = nxt, now
        self._phase_hb_count = self.tel.heartbeat_count
        self._cmd = None
        if prev is not nxt:
            self._emit(Notice(f"{prev.value} -> {nxt.value} ({event})"))
            self._enter(now, prev)

    def _finish(self, now: float, event: str, outcome: Outcome, reason: str) -> None:
        self.outcome, self.reason = outcome, reason
        self._go(now, event)
        level = "info" if outcome is Outcome.COMPLETED else "error"
        self._emit(Notice(reason, level))
        self._emit(Finished(outcome, reason))

    def _abort(self, now: float, outcome: Outcome, reason: str) -> None:
        if self.abort_outcome is None:
            self.abort_outcome, self.abort_reason = outcome, reason
        if self.phase is P.PREFLIGHT:
            self._finish(now, "abort", outcome, reason)
            return
        level = "warn" if outcome is Outcome.INTERRUPTED else "error"
        self._emit(Notice(reason, level))
        if self.phase is P.TRACKING:
            self._emit(StopTrajectory(now))
        # (ARMING goes to DISARMING even if no heartbeat says armed yet: the arm command may
        # have been accepted on the way.)
        if (self.phase, "abort") in TRANSITIONS and self.phase not in (P.LANDING, P.DISARMING, P.HOLD_REQUEST):
            self._go(now, "abort")

    def _offboard_now(self) -> bool:
        hb = self.tel.heartbeat
        return hb is not None and self.profile.is_offboard(hb)

    def _send_command(self, now: float, key, msg) -> None:
        self._cmd = _Pending(key, msg, now)
        self._emit(Send(msg))

    def _on_ack(self, msg, now: float) -> None:
        self._cmd_done[msg.command] = msg.result
        if msg.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL and msg.result != mavlink2.MAV_RESULT_ACCEPTED:
            self._emit(Notice(f"the autopilot refused a message rate ({result_name(msg.result)}): "
                              f"telemetry may come slower than the control rate", "warn"))
            return
        if msg.result not in (mavlink2.MAV_RESULT_ACCEPTED, mavlink2.MAV_RESULT_IN_PROGRESS):
            # the autopilot's reason: its recent warnings, less the answers to optional reads
            texts = [t for t in self.tel.texts_since(now - 1.0)
                     if not any(f"'{name}'" in t for name in OPTIONAL_PARAMS)]
            why = f"{command_name(msg.command)} {result_name(msg.result)}"
            if texts:
                why += ": " + "; ".join(texts)
            self._cmd_failed[msg.command] = why
        if self._cmd is not None and self._cmd.key == msg.command and msg.result != mavlink2.MAV_RESULT_IN_PROGRESS:
            self._cmd = None

    def _on_param(self, msg, now: float) -> None:
        name = _param_id(msg)
        self.params[name] = ParamValue(float(msg.param_value), "autopilot")
        fix = self._fix
        if fix is not None and name == fix.name:
            self._on_fix_value(float(msg.param_value), now)
            return
        if self._lockstep_pending and name == "QL_LOCKSTEP_HZ":
            # The echo of our PARAM_SET; an unchanged value is a refusal: keep retrying it
            # (a late answer to an earlier read looks the same) until the attempts run out.
            if abs(msg.param_value - self.cfg.rate_hz) < 1e-3:
                self._lockstep_pending = False
                self.lockstep_rate_ok = True
                self._param_pending.pop(name, None)
            return
        self._param_pending.pop(name, None)

    def _on_fix_value(self, value: float, now: float) -> None:
        """The echo of our PARAM_SET, then the answer to the read-back. An unchanged echo is
        kept waiting for (a late answer to an earlier read looks the same) until the
        attempts run out."""
        fix = self._fix
        if abs(value - fix.wanted) > 1e-3:
            return
        if self._fix_stage == "set":
            self._fix_stage = "verify"
            msg = param_request(self.vehicle, fix.name)
            self._param_pending[fix.name] = _Pending(fix.name, msg, now)
            self._emit(Send(msg))
            return
        self._param_pending.pop(fix.name, None)
        self._fix = None
        cur = "not set" if fix.current is None else f"{fix.current:g}"
        self._emit(Notice(f"{fix.name} set to {fix.wanted:g} (was {cur}) and read back: "
                          f"{self.profile.name} now takes SET_ATTITUDE_TARGET thrust as thrust"))

    def _thrust_setup(self, now: float) -> bool:
        """Preflight, once the parameters are in: does the autopilot read thrust as thrust?
        False if the flight must stop (it has been finished)."""
        fix = self.profile.thrust_fix({k: v.value for k, v in self.params.items() if v.source == "autopilot"})
        if fix is None:
            return True
        if fix.wanted is None or not self.cfg.allow_param_write:
            self._finish(now, "abort", Outcome.NOT_CONFIGURED, fix.message)
            return False
        self._fix, self._fix_stage = fix, "set"
        self._param_missing.discard(fix.name)
        msg = param_set(self.vehicle, fix.name, fix.wanted)
        self._param_pending[fix.name] = _Pending(fix.name, msg, now)
        self._emit(Notice(f"{fix.name} is {fix.current:g}: setting it to {fix.wanted:g} (--allow-param-write) "
                          f"so that SET_ATTITUDE_TARGET thrust is thrust, not a climb rate"))
        self._emit(Send(msg))
        return True

    def _resend(self, now: float) -> None:
        c = self._cmd
        if c is not None and now - c.last_sent >= self.cfg.command_retry_s:
            if c.attempts >= self.cfg.command_attempts:
                self._cmd = None
                self._cmd_failed[c.key] = (f"{command_name(c.key)}: no answer after "
                                           f"{c.attempts} attempts")
                self._cmd_unanswered.add(c.key)
                return
            c.attempts += 1
            c.last_sent = now
            m = c.msg
            if m.get_type() == "COMMAND_LONG":  # a retransmission says so (MAVLink command protocol)
                m = mavlink2.MAVLink_command_long_message(
                    m.target_system, m.target_component, m.command, min(255, c.attempts - 1),
                    m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
            self._emit(Send(m))
        for name, p in list(self._param_pending.items()):
            if now - p.last_sent >= self.cfg.param_retry_s:
                if p.attempts >= self.cfg.param_attempts:
                    del self._param_pending[name]
                    self._param_missing.add(name)
                    continue
                p.attempts += 1
                p.last_sent = now
                self._emit(Send(p.msg))

    def _command_result(self, key) -> tuple[bool | None, str]:
        """(True, "") accepted, (False, why) refused or unanswered, (None, "") still waiting."""
        if key in self._cmd_failed:
            self._last_unanswered = key in self._cmd_unanswered
            self._cmd_unanswered.discard(key)
            return False, self._cmd_failed.pop(key)
        if self._cmd_done.get(key) == mavlink2.MAV_RESULT_ACCEPTED:
            return True, ""
        return None, ""

    def _refusal(self) -> Outcome:
        """An acknowledged refusal is REFUSED; a command never answered is ABORTED."""
        return Outcome.ABORTED if self._last_unanswered else Outcome.REFUSED

    def _refused_word(self) -> str:
        return "not answered" if self._last_unanswered else "refused"

    def _request(self, now: float, key, msg) -> None:
        """Send `msg` as the phase's command, forgetting any earlier answer to it."""
        self._cmd_done.pop(key, None)
        self._cmd_failed.pop(key, None)
        self._cmd_unanswered.discard(key)
        self._send_command(now, key, msg)

    def _enter(self, now: float, prev: Phase) -> None:
        v, pr, cfg = self.vehicle, self.profile, self.cfg
        ph = self.phase
        if ph is P.ARMING:
            hb = self.tel.heartbeat
            mode_msg = pr.arm_mode(v)
            if mode_msg is not None and not self.tel.armed and not (hb is not None and pr.is_arm_mode(hb)):
                # ArduPilot: GUIDED first (it takes off only armed in GUIDED)
                self._arm_mode_pending = True
                self._request(now, mavlink2.MAV_CMD_DO_SET_MODE, mode_msg)
            elif not self.tel.armed:
                self._request(now, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, pr.arm(v, True))
        elif ph is P.TAKEOFF:
            for m in pr.takeoff_setup(v, cfg.takeoff_alt_m):
                self._emit(Send(m))
            self._request(now, mavlink2.MAV_CMD_NAV_TAKEOFF, pr.takeoff(v, cfg.takeoff_alt_m))
        elif ph is P.OFFBOARD_REQUEST:
            self._request(now, mavlink2.MAV_CMD_DO_SET_MODE, pr.set_offboard(v))
        elif ph is P.TRACKING:
            self._tracked = True
            self._emit(StartTrajectory(now, self.tel.position_nwu(), self.tel.yaw_nwu()))
        elif ph is P.HOLD_REQUEST:
            self._request(now, mavlink2.MAV_CMD_DO_SET_MODE, pr.set_hold(v))
        elif ph is P.LANDING:
            self._request(now, mavlink2.MAV_CMD_NAV_LAND, pr.land(v))
        elif ph is P.DISARMING:
            # Sent even if the last heartbeat said disarmed: it may predate an accepted arm
            # command, and disarming a disarmed vehicle is harmless.
            self._request(now, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, pr.arm(v, False))

    def _start(self, now: float) -> None:
        self._started = True
        self.phase_t = now
        v, cfg = self.vehicle, self.cfg
        # PX4 streams an onboard link at up to ~250 Hz; asking for more is refused by some
        # autopilots (the bundled vehicle) and silently capped by others.
        rate = min(cfg.rate_hz, TELEMETRY_MAX_HZ)
        for msg_id, hz in ((mavlink2.MAVLINK_MSG_ID_ATTITUDE, rate),
                           (mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, rate),
                           (mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 5.0)):
            self._emit(Send(message_interval(v, msg_id, hz)))
        names = (self.profile.hover_thrust_param, self.profile.offboard_loss_param,
                 *self.profile.config_params, *cfg.extra_params)
        for name in names:
            if name in self.params:
                continue
            msg = param_request(v, name)
            # optional ones are asked once more only (a vehicle that lacks them stays quiet or
            # says so; either way a second silence is an answer)
            self._param_pending[name] = _Pending(name, msg, now,
                                                 attempts=cfg.param_attempts - 1 if name in OPTIONAL_PARAMS else 1)
            self._emit(Send(msg))

    def _preflight_problems(self, now: float) -> list[str]:
        t, cfg = self.tel, self.cfg
        problems = []
        if t.heartbeat is None:
            problems.append("no heartbeat")
        elif t.heartbeat.system_status in (mavlink2.MAV_STATE_CRITICAL, mavlink2.MAV_STATE_EMERGENCY,
                                           mavlink2.MAV_STATE_FLIGHT_TERMINATION):
            problems.append(f"autopilot reports system status {t.heartbeat.system_status} (critical)")
        if self._param_pending:
            problems.append("parameters not read yet: " + ", ".join(sorted(self._param_pending)))
        if self._lockstep_pending:
            problems.append(f"lockstep rate QL_LOCKSTEP_HZ={cfg.rate_hz:g} not confirmed")
        if self._fix is not None:
            problems.append(f"{self._fix.name}={self._fix.wanted:g} not confirmed yet")
        if not self._loop_ready:
            problems.append("the setpoint loop is not set up")
        if now - t.attitude_t > cfg.telemetry_fresh_s:
            problems.append("no ATTITUDE telemetry (attitude estimate)")
        if now - t.position_t > cfg.telemetry_fresh_s:
            problems.append("no LOCAL_POSITION_NED telemetry (position estimate)")
        if t.attitude is not None and not all(math.isfinite(v) for v in (t.attitude.roll, t.attitude.pitch, t.attitude.yaw)):
            problems.append("attitude estimate is not finite")
        if t.position is not None and not all(math.isfinite(v) for v in (t.position.x, t.position.y, t.position.z)):
            problems.append("position estimate is not finite")
        return problems

    def _resolve_params(self) -> None:
        """After all reads have finished: fallbacks, lockstep request."""
        cfg, pr = self.cfg, self.profile
        for name, fallback in ((pr.hover_thrust_param, cfg.hover_thrust),
                               (pr.offboard_loss_param, cfg.offboard_loss_s)):
            if name not in self.params:
                self.params[name] = ParamValue(float(fallback), "config")
                self._emit(Notice(f"{name} not served by the autopilot: using {fallback:g} from config",
                                  "warn"))

    def _lockstep_setup(self, now: float) -> None:
        """Lockstep (ARCHITECTURE.md): a vehicle serving QL_LOCKSTEP_HZ can step by 1/rate
        per setpoint. Whether it does is QL_LOCKSTEP (1: lockstep, 0: real time) when served;
        otherwise `lockstep` stays None and the loop probes (quadlink.companion.offboard)."""
        cfg = self.cfg
        flag = self.param("QL_LOCKSTEP")
        if not cfg.want_lockstep or self.param("QL_LOCKSTEP_HZ") is None or (flag is not None and flag < 0.5):
            self.lockstep = False
            return
        self.lockstep = True if flag is not None else None
        self._lockstep_pending = True
        msg = param_set(self.vehicle, "QL_LOCKSTEP_HZ", cfg.rate_hz)
        self._param_pending["QL_LOCKSTEP_HZ"] = _Pending("QL_LOCKSTEP_HZ", msg, now)
        self._emit(Send(msg))

    def param(self, name: str) -> float | None:
        p = self.params.get(name)
        return p.value if p is not None else None

    def _step(self, now: float) -> list:
        if not self._started:
            self._start(now)
        if self.done:
            return self._drain()
        self._resend(now)
        ph, t, cfg = self.phase, self.tel, self.cfg
        age = now - self.phase_t

        if ph is P.PREFLIGHT:
            if not self._param_pending and not self._params_resolved:
                self._params_resolved = True
                self._resolve_params()
                self._lockstep_setup(now)
                if not self._thrust_setup(now):
                    return self._drain()
            if self._fix is not None and self._fix.name in self._param_missing:
                fix, stage = self._fix, self._fix_stage
                got = self.param(fix.name)
                now_is = f"it reports {got:g}" if got is not None else "no answer"
                self._finish(now, "abort", Outcome.REFUSED,
                             f"{fix.name}={fix.wanted:g} was not {'accepted' if stage == 'set' else 'read back'} "
                             f"({now_is}): set it on the autopilot (param set {fix.name} {fix.wanted:g}); "
                             f"not flying thrust as a climb rate")
                return self._drain()
            if self._lockstep_pending and "QL_LOCKSTEP_HZ" in self._param_missing:
                self._lockstep_pending = False
                if self.lockstep:
                    self._finish(now, "abort", Outcome.ABORTED,
                                 f"preflight failed: the lockstep vehicle refused QL_LOCKSTEP_HZ="
                                 f"{cfg.rate_hz:g} (lockstep needs 1000/N Hz: 50, 100, 200, 250, 500)")
                    return self._drain()
                self._emit(Notice(f"the vehicle refused QL_LOCKSTEP_HZ={cfg.rate_hz:g} (lockstep "
                                  f"needs 1000/N Hz): no lockstep at this rate", "warn"))
            problems = self._preflight_problems(now)
            if not problems:
                airborne = t.armed and (t.landed_state == mavlink2.MAV_LANDED_STATE_IN_AIR or t.alt_m > 0.5)
                self._go(now, "ready_in_air" if airborne else "ready_on_ground")
            elif age > cfg.preflight_timeout_s:
                self._finish(now, "abort", Outcome.ABORTED,
                             f"preflight checks failed after {cfg.preflight_timeout_s:g} s: " + "; ".join(problems))

        elif ph is P.ARMING and self._arm_mode_pending:
            ok, why = self._command_result(mavlink2.MAV_CMD_DO_SET_MODE)
            fresh_hb = self.tel.heartbeat_count > self._phase_hb_count
            if ok or (fresh_hb and self.profile.is_arm_mode(t.heartbeat)):
                self._arm_mode_pending = False
                self._request(now, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, self.profile.arm(self.vehicle, True))
            elif ok is False:
                self._finish(now, "give_up", self._refusal(), f"the mode change before arming was {self._refused_word()}: {why}")

        elif ph is P.ARMING:
            ok, why = self._command_result(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM)
            if t.armed or ok:  # PX4 acknowledges once armed; the heartbeat comes at 1 Hz
                self._go(now, "armed")
            elif ok is False:
                self._finish(now, "give_up", self._refusal(), f"arming {self._refused_word()}: {why}")
            elif age > cfg.command_retry_s * (cfg.command_attempts + 1):
                self._finish(now, "give_up", Outcome.REFUSED, "arming: accepted but the vehicle never reported armed")

        elif ph is P.TAKEOFF:
            ok, why = self._command_result(mavlink2.MAV_CMD_NAV_TAKEOFF)
            if ok is False:
                self._abort(now, self._refusal(), f"takeoff {self._refused_word()}: {why}")
            elif t.alt_m >= 0.9 * cfg.takeoff_alt_m and (
                    t.landed_state == mavlink2.MAV_LANDED_STATE_IN_AIR  # takeoff done (5 Hz)
                    or (self.tel.heartbeat_count > self._phase_hb_count and not self.profile.is_takeoff(t.heartbeat))):
                self._go(now, "at_altitude")
            elif not t.armed and self.tel.heartbeat_count > self._phase_hb_count:
                self._finish(now, "give_up", Outcome.ABORTED, "takeoff: the vehicle disarmed")
            elif age > cfg.takeoff_timeout_s:
                self._abort(now, Outcome.ABORTED,
                            f"takeoff did not reach {0.9 * cfg.takeoff_alt_m:.2f} m within {cfg.takeoff_timeout_s:g} s (at {t.alt_m:.2f} m)")

        elif ph is P.PRIMING:
            if not self.profile.offboard_needs_stream:
                self._go(now, "primed")  # ArduPilot's GUIDED takes setpoints at once
            elif (self._first_setpoint_t is not None and self._setpoints_sent >= cfg.priming_min
                    and now - max(self._first_setpoint_t, self.phase_t) >= cfg.priming_s):
                self._go(now, "primed")
            elif age > cfg.priming_s + 5.0:
                self._abort(now, Outcome.ABORTED, f"no setpoints were streamed within "
                                                  f"{cfg.priming_s + 5.0:g} s: not requesting offboard")

        elif ph is P.OFFBOARD_REQUEST:
            ok, why = self._command_result(mavlink2.MAV_CMD_DO_SET_MODE)
            # PX4 switches mode before it acknowledges, so an accepted ack is confirmation.
            if ok or self._offboard_now():
                self._go(now, "offboard")
            elif ok is False:
                self._abort(now, self._refusal(), f"offboard {self._refused_word()}: {why}")

        elif ph is P.TRACKING:
            # Only a heartbeat sent after the switch can say the autopilot has left offboard.
            if self.tel.heartbeat_count > self._phase_hb_count and not self._offboard_now():
                mode = self.profile.mode_name(t.heartbeat) if t.heartbeat else "?"
                texts = t.texts_since(now - 2.0)
                self._emit(StopTrajectory(now))
                self._finish(now, "took_over", Outcome.TOOK_OVER,
                             f"the autopilot left offboard by itself (now {mode})"
                             + (": " + "; ".join(texts) if texts else ""))
            elif age >= cfg.duration_s:
                self._emit(StopTrajectory(now))
                self._go(now, "trajectory_done")

        elif ph is P.HOLD_REQUEST:
            ok, why = self._command_result(mavlink2.MAV_CMD_DO_SET_MODE)
            fresh_hb = self.tel.heartbeat_count > self._phase_hb_count
            if ok or (fresh_hb and self.profile.is_hold(t.heartbeat)):
                self._go(now, "holding")
            elif ok is False or age > cfg.command_retry_s * (cfg.command_attempts + 1):
                self._emit(Notice(f"hold not confirmed ({why or 'no hold mode reported'}): landing directly", "warn"))
                self._go(now, "hold_failed")

        elif ph is P.HOLDING:
            hold = 0.5 if self.abort_outcome is not None else cfg.hold_s
            if age >= hold:
                self._go(now, "hold_done")

        elif ph is P.LANDING:
            ok, why = self._command_result(mavlink2.MAV_CMD_NAV_LAND)
            if ok is False:
                self._emit(Notice(f"land command failed ({why}): retrying", "warn"))
                self._request(now, mavlink2.MAV_CMD_NAV_LAND, self.profile.land(self.vehicle))
            # Landed: the autopilot says so, or (if it sends no EXTENDED_SYS_STATE) the vehicle
            # has sat within 5 cm of the ground, not moving, for a second.
            p = t.position
            low = p is not None and -p.z < 0.05 and abs(p.vz) < 0.1
            self._low_since = (self._low_since if self._low_since is not None else now) if low else None
            if not t.armed and self.tel.heartbeat_count > self._phase_hb_count:
                self._complete(now, "disarmed")
            elif (t.landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND
                  or (self._low_since is not None and now - self._low_since >= 1.0)):
                self._go(now, "landed")
            elif age > cfg.landing_timeout_s:
                self._finish(now, "give_up", self.abort_outcome or Outcome.ABORTED,
                             f"landing not confirmed within {cfg.landing_timeout_s:g} s (at {t.alt_m:.2f} m)")

        elif ph is P.DISARMING:
            ok, why = self._command_result(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM)
            if ok or (not t.armed and self.tel.heartbeat_count > self._phase_hb_count):
                self._complete(now, "disarmed")
            elif ok is False or age > cfg.disarm_timeout_s:
                self._emit(Notice(f"disarm not confirmed ({why or 'timeout'}): the autopilot will auto-disarm", "warn"))
                self._complete(now, "disarm_failed")
        return self._drain()

    def _complete(self, now: float, event: str) -> None:
        if self.abort_outcome is not None:
            reason = self.abort_reason
            if self.abort_outcome is Outcome.INTERRUPTED:
                reason = "interrupted: handed to hold, landed and disarmed"
            self._finish(now, event, self.abort_outcome, reason)
        else:
            self._finish(now, event, Outcome.COMPLETED, Outcome.COMPLETED.meaning)
