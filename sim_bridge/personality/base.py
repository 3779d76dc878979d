"""What both personalities share: the internal modes and events, the mode-request events,
the refusal record, and the `Personality` interface (sim_bridge/personality/__init__.py)."""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from enum import Enum

from ..vehicle_config import ParamDef

NAN = float("nan")

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as _mav  # noqa: E402  (constants only)

MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4 = _mav.MAV_AUTOPILOT_ARDUPILOTMEGA, _mav.MAV_AUTOPILOT_PX4
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = _mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
MAV_MODE_FLAG_AUTO_ENABLED = _mav.MAV_MODE_FLAG_AUTO_ENABLED
MAV_MODE_FLAG_GUIDED_ENABLED = _mav.MAV_MODE_FLAG_GUIDED_ENABLED
MAV_MODE_FLAG_STABILIZE_ENABLED = _mav.MAV_MODE_FLAG_STABILIZE_ENABLED
MAV_MODE_FLAG_MANUAL_INPUT_ENABLED = _mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
MAV_RESULT_DENIED, MAV_RESULT_FAILED = _mav.MAV_RESULT_DENIED, _mav.MAV_RESULT_FAILED
MAV_RESULT_TEMPORARILY_REJECTED = _mav.MAV_RESULT_TEMPORARILY_REJECTED
MAV_CMD_DO_SET_MODE, MAVLINK_MSG_ID_SET_MODE = _mav.MAV_CMD_DO_SET_MODE, _mav.MAVLINK_MSG_ID_SET_MODE
_CAP_MAVLINK2 = _mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
_CAP_PARAM_FLOAT = _mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
_CAP_COMMAND_INT = _mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
_CAP_SET_ATTITUDE_TARGET = _mav.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
_CAP_SET_POSITION_TARGET_LOCAL_NED = _mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
_CAP_MISSION_FLOAT = _mav.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
_CAP_MISSION_INT = _mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
_CAP_FLIGHT_TERMINATION = _mav.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION


class Mode(Enum):
    """What the autopilot does (the value is PX4's name, used in PX4's texts)."""

    HOLD = "AUTO.LOITER"          # ArduPilot: LOITER
    TAKEOFF = "AUTO.TAKEOFF"      # ArduPilot: GUIDED's takeoff
    LAND = "AUTO.LAND"
    RTL = "AUTO.RTL"
    OFFBOARD = "OFFBOARD"         # PX4 only
    STABILIZE = "STABILIZE"       # ArduPilot only
    GUIDED = "GUIDED"             # ArduPilot only: hold, or track GUIDED setpoints
    GUIDED_NOGPS = "GUIDED_NOGPS"  # ArduPilot only: SET_ATTITUDE_TARGET only
    RTL_LAND = "RTL.LAND"         # ArduPilot only: RTL's final descent
    ALT_HOLD = "ALT_HOLD"         # ArduPilot only: level, climb rate from the pilot's throttle
    BRAKE = "BRAKE"               # ArduPilot only: stop and hold position and altitude


class Event(Enum):
    ARM = "arm"
    DISARM = "disarm"                  # commanded, auto-disarm, crash
    REQUEST_HOLD = "request hold"
    REQUEST_TAKEOFF = "request takeoff"
    REQUEST_LAND = "request land"
    REQUEST_RTL = "request RTL"
    REQUEST_OFFBOARD = "request offboard"
    REQUEST_STABILIZE = "request STABILIZE"
    REQUEST_GUIDED = "request GUIDED"
    REQUEST_GUIDED_NOGPS = "request GUIDED_NOGPS"
    REQUEST_ALT_HOLD = "request ALT_HOLD"
    REQUEST_BRAKE = "request BRAKE"
    TAKEOFF_DONE = "takeoff done"
    SETPOINT_TAKES_OVER = "setpoint takes over the takeoff"  # ArduPilot GUIDED
    RTL_HOME = "RTL arrived home"
    OFFBOARD_LOST = "offboard setpoints lost"
    FAILSAFE_LAND = "failsafe land"
    REBOOT = "reboot"


REQUEST_EVENT = {Mode.HOLD: Event.REQUEST_HOLD, Mode.TAKEOFF: Event.REQUEST_TAKEOFF,
                 Mode.LAND: Event.REQUEST_LAND, Mode.RTL: Event.REQUEST_RTL,
                 Mode.OFFBOARD: Event.REQUEST_OFFBOARD, Mode.STABILIZE: Event.REQUEST_STABILIZE,
                 Mode.GUIDED: Event.REQUEST_GUIDED, Mode.GUIDED_NOGPS: Event.REQUEST_GUIDED_NOGPS,
                 Mode.ALT_HOLD: Event.REQUEST_ALT_HOLD, Mode.BRAKE: Event.REQUEST_BRAKE}


@dataclass(frozen=True, slots=True)
class ModeRefusal:
    """A mode request that names no mode this vehicle can fly: the result and the text."""

    result: int
    text: str


class Personality:
    """What a MAVLink client sees of one autopilot. Subclasses fill in the data."""

    name: str                   # as in sim.toml / --autopilot
    title: str                  # as in texts
    mav_autopilot: int
    version_key: str            # the [identity] setting with its flight_sw_version
    capabilities: int
    boot_mode: Mode
    transitions: dict
    param_defs: tuple[ParamDef, ...]
    quantities: dict            # quantity -> (parameter, factor to SI)
    force_arm: frozenset        # COMPONENT_ARM_DISARM param2 values that skip the checks
    force_disarm: frozenset
    arm_refused_result: int
    mode_refused_result: int
    set_mode_ack_command: int   # COMMAND_ACK.command answering a SET_MODE message
    setpoint_modes: dict        # message type -> modes accepting it (None: every mode)
    # What an attitude setpoint's body rates are: "yaw" (PX4: only the yaw rate, a feed-forward
    # about world z) or "body" (ArduCopter 4.5+: all three FRD body rates or none, a feed-forward)
    attitude_rates: str
    takeoff_alt_relative: bool  # NAV_TAKEOFF param7 above home (ArduPilot) or AMSL (PX4)
    takeoff_needs_armed: bool   # ArduPilot: armed, landed and in GUIDED
    reposition_mode: Mode       # DO_REPOSITION flies there in this mode
    # COMMAND_INT frames DO_REPOSITION is taken in (None: any); others are answered
    # MAV_RESULT_COMMAND_UNSUPPORTED_MAV_FRAME
    reposition_int_frames: tuple | None = None
    landing_modes: frozenset
    arm_texts: dict
    mode_names: dict            # Mode -> (name, custom_mode)

    def __init__(self):
        self.param_by_name = {d.name: d for d in self.param_defs}
        self.modes = frozenset(m for m, _ in self.transitions)

    def __repr__(self) -> str:
        return f"<{self.name} personality>"

    # identity and modes
    def mode_name(self, mode: Mode) -> str:
        return self.mode_names[mode][0]

    def custom_mode(self, mode: Mode) -> int:
        return self.mode_names[mode][1]

    def base_mode_flags(self, mode: Mode) -> int:
        raise NotImplementedError

    def decode_set_mode(self, custom_mode: int):
        """SET_MODE's custom_mode -> Mode or ModeRefusal."""
        raise NotImplementedError

    def decode_do_set_mode(self, p: tuple):
        """MAV_CMD_DO_SET_MODE's params (p[0] = base mode) -> Mode or ModeRefusal (None if a
        parameter that must be a whole number is not)."""
        raise NotImplementedError

    def mode_refused_text(self, mode: Mode, reason: str) -> str:
        raise NotImplementedError

    def arm_text(self, code: str, **fields) -> str:
        return self.arm_texts[code].format(**fields)

    def quantity(self, params: dict, what: str) -> float:
        """A quantity the autopilot needs, in SI units, from the parameter that holds it."""
        name, factor = self.quantities[what]
        return params[name] * factor

    def accepts_setpoint(self, kind: str, mode: Mode) -> bool:
        modes = self.setpoint_modes.get(kind)
        return modes is None or mode in modes

    def thrust_meaning(self, thrust: float, params: dict) -> tuple[float, float]:
        """SET_ATTITUDE_TARGET.thrust -> (normalized thrust, climb rate up [m/s]); the unused
        one is NaN."""
        return thrust, NAN

    def thrust_angle_boost(self, params: dict) -> bool:
        """Whether a normalized thrust setpoint is divided by cos(tilt) before the motors."""
        return False

    def auto_disarm_after_s(self, mode: Mode, took_off: bool, params: dict) -> float | None:
        """Seconds on the ground (armed) before auto-disarm, or None: never."""
        raise NotImplementedError

    def setpoint_unsupported(self, kind: str, version: tuple) -> str | None:
        """Why a setpoint message is no input at all of this autopilot at `version`, or None."""
        return None

    def land_speed_m_s(self, height_m: float, params: dict) -> float:
        """LAND's descent rate [m/s] at `height_m` above home."""
        return self.quantity(params, "land_speed_m_s")

    def pilot_climb_m_s(self, rc_throttle: float, params: dict) -> float:
        """The climb rate [m/s, up] the pilot's throttle asks for in LOITER / ALT_HOLD (PX4's
        Hold takes no stick: 0)."""
        return 0.0

    def land_detector_s(self, params: dict) -> float:
        """How long after touchdown the land detector says landed (EXTENDED_SYS_STATE, disarm)."""
        return 0.0

    ready_text = ""                     # said when the estimator has a position (PX4: nothing)
    disarm_needs_land_complete = False  # ArduCopter refuses a GCS disarm until its land detector is sure
    position_modes = frozenset()        # modes refused while the estimator has no position

    def not_ready_text(self, fraction: float) -> str:
        """What the autopilot says while its estimator is not ready (`fraction` of the delay
        gone): a pre-arm failure in its own words."""
        raise NotImplementedError


def _as_int(v) -> int | None:
    """A command parameter that must be a whole number, or None (NaN, inf, fractional)."""
    if not math.isfinite(v) or v != round(v) or abs(v) > 2 ** 31:
        return None
    return int(v)
