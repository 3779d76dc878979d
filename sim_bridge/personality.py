"""The two faces the bundled vehicle shows on MAVLink: PX4 (v1.14) and ArduCopter (4.2 and newer).

The physics, the inner loops and the autopilot's machinery are the same for both; everything
a MAVLink client can tell apart lives here, as one object per personality:

- identity: HEARTBEAT autopilot and base_mode flags, AUTOPILOT_VERSION;
- modes: which internal `Mode`s exist, their names and custom_mode numbers, how SET_MODE and
  MAV_CMD_DO_SET_MODE name them, the boot mode, and the table of legal transitions
  (`transitions`: (mode, event) -> mode, the only place a mode changes);
- arming: the force magic numbers, the refusal result and the wording of refusal texts;
- setpoints: in which modes each setpoint message is accepted, and what SET_ATTITUDE_TARGET's
  thrust field means (`thrust_meaning`);
- parameters: the table served over the PARAM protocol (`param_defs`) and, for every
  quantity the autopilot needs, which parameter holds it and in which unit (`quantity`).

Sources (read, not copied): PX4 px4_custom_mode.h, commander and mc_pos_control; ArduCopter
mode.h (mode numbers), GCS_Mavlink.cpp handle_message_set_attitude_target (thrust -> climb
rate through WPNAV_SPEED_UP/DN unless GUID_OPTIONS bit 3), mode_guided.cpp angle_control_run
(GUID_TIMEOUT: level, zero climb rate), GCS_Common.cpp (SET_MODE is acknowledged with
COMMAND_ACK command = 11; arming forced by param2 = 2989, disarming by 21196).

Internal modes that have no number of their own show the number of the mode they belong to:
ArduPilot's GUIDED takeoff is `Mode.TAKEOFF` shown as GUIDED (4), the final descent of its
RTL is `Mode.RTL_LAND` shown as RTL (6).
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from enum import Enum

from .vehicle_config import ARDUPILOT_PARAM_DEFS, PX4_PARAM_DEFS, ParamDef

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


def _px4_transitions() -> dict:
    modes = (Mode.HOLD, Mode.TAKEOFF, Mode.LAND, Mode.RTL, Mode.OFFBOARD)
    t = {}
    for m in modes:
        for to in modes:
            t[(m, REQUEST_EVENT[to])] = to
        t[(m, Event.REBOOT)] = Mode.HOLD
        # Disarming leaves LAND/RTL for Hold so that the vehicle can be armed again.
        t[(m, Event.DISARM)] = Mode.HOLD if m in (Mode.LAND, Mode.RTL) else m
    for m in (Mode.HOLD, Mode.TAKEOFF, Mode.OFFBOARD):  # PX4 cannot arm in LAND or RTL
        t[(m, Event.ARM)] = m
    t[(Mode.TAKEOFF, Event.TAKEOFF_DONE)] = Mode.HOLD
    t[(Mode.RTL, Event.RTL_HOME)] = Mode.LAND
    t[(Mode.OFFBOARD, Event.OFFBOARD_LOST)] = Mode.HOLD
    t[(Mode.HOLD, Event.FAILSAFE_LAND)] = Mode.LAND
    return t


def _ardupilot_transitions() -> dict:
    user = (Mode.STABILIZE, Mode.GUIDED, Mode.GUIDED_NOGPS, Mode.HOLD, Mode.RTL, Mode.LAND,
            Mode.ALT_HOLD, Mode.BRAKE)
    modes = user + (Mode.TAKEOFF, Mode.RTL_LAND)
    t = {}
    for m in modes:
        for to in user:
            t[(m, REQUEST_EVENT[to])] = to
        t[(m, Event.REBOOT)] = Mode.STABILIZE
        t[(m, Event.DISARM)] = m  # ArduPilot keeps its mode (LAND stays LAND, and is not armable)
    for m in (Mode.STABILIZE, Mode.GUIDED, Mode.GUIDED_NOGPS, Mode.HOLD, Mode.ALT_HOLD):  # allows_arming()
        t[(m, Event.ARM)] = m
    t[(Mode.GUIDED, Event.REQUEST_TAKEOFF)] = Mode.TAKEOFF  # MAV_CMD_NAV_TAKEOFF, GUIDED only
    t[(Mode.TAKEOFF, Event.TAKEOFF_DONE)] = Mode.GUIDED
    t[(Mode.TAKEOFF, Event.SETPOINT_TAKES_OVER)] = Mode.GUIDED
    t[(Mode.RTL, Event.RTL_HOME)] = Mode.RTL_LAND
    return t


@dataclass(frozen=True, slots=True)
class ModeRefusal:
    """A mode request that names no mode this vehicle can fly: the result and the text."""

    result: int
    text: str


# Arming refusals: code -> text template, per personality. Fields: crash, mode, tilt, limit, pct.
_PX4_ARM_TEXTS = {
    "crashed": "Arming denied: crashed ({crash}); reboot to reset",
    "mode": "Arming denied: not possible in {mode}",
    "offboard_stream": "Arming denied: OFFBOARD without a setpoint stream",
    "not_landed": "Arming denied: not landed",
    "tilt": "Arming denied: tilted {tilt:.0f} deg (limit {limit:.0f} deg)",
    "battery": "Arming denied: battery low ({pct:.0f} %)",
    "estimator": "Arming denied: {why}",
}
_ARDUPILOT_ARM_TEXTS = {  # ArduPilot: "PreArm: " for pre-arm checks, "Arm: " for arm checks
    "crashed": "PreArm: Crashed ({crash}); reboot to reset",
    "mode": "Arm: {mode} mode not armable",
    "not_landed": "Arm: Not landed",
    "tilt": "Arm: Leaning {tilt:.0f} deg (ANGLE_MAX {limit:.0f} deg)",
    "battery": "PreArm: Battery 1 below minimum arming capacity ({pct:.0f} %)",
    "estimator": "{why}",
}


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
    takeoff_alt_relative: bool  # NAV_TAKEOFF param7 above home (ArduPilot) or AMSL (PX4)
    takeoff_needs_armed: bool   # ArduPilot: armed, landed and in GUIDED
    reposition_mode: Mode       # DO_REPOSITION flies there in this mode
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

    disarm_needs_land_complete = False  # ArduCopter refuses a GCS disarm until its land detector is sure
    position_modes = frozenset()        # modes refused while the estimator has no position

    def not_ready_text(self, fraction: float) -> str:
        """What the autopilot says while its estimator is not ready (`fraction` of the delay
        gone): a pre-arm failure in its own words."""
        raise NotImplementedError


class PX4Personality(Personality):
    name = "px4"
    title = "PX4"
    mav_autopilot = MAV_AUTOPILOT_PX4
    version_key = "px4_version"
    capabilities = (_CAP_PARAM_FLOAT | _CAP_COMMAND_INT | _CAP_SET_ATTITUDE_TARGET
                    | _CAP_SET_POSITION_TARGET_LOCAL_NED | _CAP_MAVLINK2)
    boot_mode = Mode.HOLD
    transitions = _px4_transitions()
    param_defs = PX4_PARAM_DEFS
    quantities = {"land_speed_m_s": ("MPC_LAND_SPEED", 1.0), "takeoff_speed_m_s": ("MPC_TKO_SPEED", 1.0),
                  "rtl_alt_m": ("RTL_RETURN_ALT", 1.0), "goto_xy_m_s": ("MPC_XY_VEL_MAX", 1.0),
                  "goto_up_m_s": ("MPC_Z_VEL_MAX_UP", 1.0), "goto_dn_m_s": ("MPC_Z_VEL_MAX_DN", 1.0),
                  "goto_acc_m_s2": ("MPC_ACC_HOR", 1.0), "arm_tilt_deg": ("QL_ARM_TILT", 1.0),
                  "default_takeoff_alt_m": ("MIS_TAKEOFF_ALT", 1.0),
                  "setpoint_timeout_s": ("COM_OF_LOSS_T", 1.0)}
    force_arm = frozenset({21196.0})
    force_disarm = frozenset({21196.0})
    arm_refused_result = MAV_RESULT_TEMPORARILY_REJECTED
    mode_refused_result = MAV_RESULT_TEMPORARILY_REJECTED
    set_mode_ack_command = MAV_CMD_DO_SET_MODE  # PX4 answers SET_MODE as if it were DO_SET_MODE
    setpoint_modes = {}  # every setpoint in every mode (tracked in OFFBOARD)
    takeoff_alt_relative = False
    takeoff_needs_armed = False
    reposition_mode = Mode.HOLD
    landing_modes = frozenset({Mode.LAND})
    arm_texts = _PX4_ARM_TEXTS

    # px4_custom_mode.h
    MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED = 1, 2, 3, 4, 5, 6, 7
    AUTO_TAKEOFF, AUTO_LOITER, AUTO_MISSION, AUTO_RTL, AUTO_LAND = 2, 3, 4, 5, 6
    MANUAL_NAMES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 5: "ACRO", 7: "STABILIZED"}
    mode_names = {Mode.HOLD: ("AUTO.LOITER", (3 << 24) | (4 << 16)),
                  Mode.TAKEOFF: ("AUTO.TAKEOFF", (2 << 24) | (4 << 16)),
                  Mode.LAND: ("AUTO.LAND", (6 << 24) | (4 << 16)),
                  Mode.RTL: ("AUTO.RTL", (5 << 24) | (4 << 16)),
                  Mode.OFFBOARD: ("OFFBOARD", 6 << 16)}

    def base_mode_flags(self, mode: Mode) -> int:
        return (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED
                | MAV_MODE_FLAG_GUIDED_ENABLED | MAV_MODE_FLAG_AUTO_ENABLED)

    def _decode(self, main: int, sub: int):
        if main == self.MAIN_OFFBOARD:
            return Mode.OFFBOARD
        if main == self.MAIN_AUTO:
            want = {self.AUTO_LOITER: Mode.HOLD, self.AUTO_TAKEOFF: Mode.TAKEOFF,
                    self.AUTO_LAND: Mode.LAND, self.AUTO_RTL: Mode.RTL}.get(sub)
            if want is not None:
                return want
            why = ("no mission support (AUTO.MISSION)" if sub == self.AUTO_MISSION
                   else f"AUTO sub mode {sub} unsupported")
            return ModeRefusal(MAV_RESULT_DENIED, f"Mode change denied: {why}")
        if main in self.MANUAL_NAMES:
            return ModeRefusal(MAV_RESULT_DENIED, f"Mode change denied: {self.MANUAL_NAMES[main]} "
                                                  f"needs manual control input (no RC)")
        return ModeRefusal(MAV_RESULT_DENIED, f"Mode change denied: unknown PX4 main mode {main}")

    def decode_set_mode(self, custom_mode: int):
        return self._decode((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)

    def decode_do_set_mode(self, p: tuple):
        main, sub = _as_int(p[1]), _as_int(p[2]) or 0  # sub may be NaN/0: none
        if main is None:
            return None
        return self._decode(main, sub)

    no_custom_flag_text = "Mode change denied: set MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and a PX4 custom mode"
    do_set_mode_usage_text = "Mode change denied: base mode {p0} and custom main mode {p1} must be given"

    def mode_refused_text(self, mode: Mode, reason: str) -> str:
        return f"Switching to {self.mode_name(mode)} denied: {reason}"

    def auto_disarm_after_s(self, mode, took_off, params):
        if took_off:
            t = params["COM_DISARM_LAND"]
        elif mode is Mode.TAKEOFF:
            return None
        else:
            t = params["COM_DISARM_PRFLT"]
        return t if t >= 0.0 else None

    def land_speed_m_s(self, height_m, params):
        """FlightTaskAuto _getLandSpeed: math::gradual from MPC_LAND_SPEED at MPC_LAND_ALT2 to
        the descent limit MPC_Z_VEL_MAX_DN at MPC_LAND_ALT1 (height above home here)."""
        slow = params["MPC_LAND_SPEED"]
        fast = max(slow, params["MPC_Z_VEL_MAX_DN"])
        lo = params["MPC_LAND_ALT2"]
        hi = max(params["MPC_LAND_ALT1"], lo)
        if height_m <= lo:
            return slow
        if height_m >= hi:
            return fast
        return slow + (fast - slow) * (height_m - lo) / (hi - lo)

    def setpoint_unsupported(self, kind, version):
        if kind == "SET_ACTUATOR_CONTROL_TARGET" and version >= (1, 14, 0):
            v = ".".join(map(str, version))
            return f"{kind} is not an input of PX4 {v} (removed in 1.14; use SET_ATTITUDE_TARGET)"
        return None

    def not_ready_text(self, fraction):
        # PX4's health and arming checks (commander/HealthAndArmingChecks), reported as
        # "Preflight Fail: ..." until the estimator has a position
        if fraction < 2.0 / 3.0:
            return "Preflight Fail: GPS fix too low"
        return "Preflight Fail: ekf2 horizontal position estimate not valid"


# ArduCopter mode numbers (ArduCopter/mode.h); the ones this vehicle flies map to a Mode.
ARDUCOPTER_MODES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER",
                    6: "RTL", 7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP",
                    15: "AUTOTUNE", 16: "POSHOLD", 17: "BRAKE", 18: "THROW", 19: "AVOID_ADSB",
                    20: "GUIDED_NOGPS", 21: "SMART_RTL", 22: "FLOWHOLD", 23: "FOLLOW", 24: "ZIGZAG",
                    25: "SYSTEMID", 26: "AUTOROTATE", 27: "AUTO_RTL", 28: "TURTLE"}
GUID_OPTIONS_THRUST_AS_THRUST = 8  # bit 3: SET_ATTITUDE_TARGET's thrust is thrust, not climb rate
LAND_DETECTOR_TRIGGER_S = 1.0      # ArduCopter's land detector, then LAND disarms at once
THR_DZ = 0.1                       # THR_DZ 100 (of 1000): the throttle dead band around mid stick
LAND_POS_Z_P = 1.0                 # PSC_POSZ_P
LAND_ACCEL_Z_M_S2 = 2.5            # the vertical acceleration limit of LAND's approach (250 cm/s/s)


def sqrt_controller(error: float, p: float, accel: float) -> float:
    """AP_Math sqrt_controller without the dt limit: linear near zero, then the speed from
    which `accel` stops within `error`."""
    linear = accel / (p * p)
    if abs(error) <= linear:
        return p * error
    v = math.sqrt(2.0 * accel * (abs(error) - linear / 2.0))
    return math.copysign(v, error)


class ArduPilotPersonality(Personality):
    name = "ardupilot"
    title = "ArduCopter"
    mav_autopilot = MAV_AUTOPILOT_ARDUPILOTMEGA
    version_key = "ardupilot_version"
    capabilities = (_CAP_MISSION_FLOAT | _CAP_MISSION_INT | _CAP_COMMAND_INT | _CAP_PARAM_FLOAT
                    | _CAP_SET_POSITION_TARGET_LOCAL_NED | _CAP_SET_ATTITUDE_TARGET
                    | _CAP_FLIGHT_TERMINATION | _CAP_MAVLINK2)
    boot_mode = Mode.STABILIZE
    transitions = _ardupilot_transitions()
    param_defs = ARDUPILOT_PARAM_DEFS
    quantities = {"land_speed_m_s": ("LAND_SPEED", 0.01), "takeoff_speed_m_s": ("WPNAV_SPEED_UP", 0.01),
                  "rtl_alt_m": ("RTL_ALT", 0.01), "goto_xy_m_s": ("WPNAV_SPEED", 0.01),
                  "goto_up_m_s": ("WPNAV_SPEED_UP", 0.01), "goto_dn_m_s": ("WPNAV_SPEED_DN", 0.01),
                  "goto_acc_m_s2": ("WPNAV_ACCEL", 0.01), "arm_tilt_deg": ("ANGLE_MAX", 0.01),
                  "setpoint_timeout_s": ("GUID_TIMEOUT", 1.0)}
    force_arm = frozenset({2989.0, 21196.0})  # GCS.h magic_force_arm_value, magic_force_arm_disarm_value
    force_disarm = frozenset({21196.0})
    arm_refused_result = MAV_RESULT_FAILED
    mode_refused_result = MAV_RESULT_FAILED
    set_mode_ack_command = MAVLINK_MSG_ID_SET_MODE  # GCS_Common.cpp handle_set_mode
    _GUIDED = frozenset({Mode.GUIDED, Mode.TAKEOFF})
    setpoint_modes = {"SET_ATTITUDE_TARGET": _GUIDED | {Mode.GUIDED_NOGPS},
                      "SET_POSITION_TARGET_LOCAL_NED": _GUIDED,
                      "SET_ACTUATOR_CONTROL_TARGET": frozenset()}  # ArduPilot has no such input
    takeoff_alt_relative = True
    takeoff_needs_armed = True
    reposition_mode = Mode.GUIDED
    landing_modes = frozenset({Mode.LAND, Mode.RTL_LAND})
    arm_texts = _ARDUPILOT_ARM_TEXTS
    mode_names = {Mode.STABILIZE: ("STABILIZE", 0), Mode.GUIDED: ("GUIDED", 4), Mode.TAKEOFF: ("GUIDED", 4),
                  Mode.HOLD: ("LOITER", 5), Mode.RTL: ("RTL", 6), Mode.RTL_LAND: ("RTL", 6),
                  Mode.LAND: ("LAND", 9), Mode.GUIDED_NOGPS: ("GUIDED_NOGPS", 20),
                  Mode.ALT_HOLD: ("ALT_HOLD", 2), Mode.BRAKE: ("BRAKE", 17)}
    _BY_NUMBER = {0: Mode.STABILIZE, 2: Mode.ALT_HOLD, 4: Mode.GUIDED, 5: Mode.HOLD, 6: Mode.RTL,
                  9: Mode.LAND, 17: Mode.BRAKE, 20: Mode.GUIDED_NOGPS}
    disarm_needs_land_complete = True  # AP_Arming_Copter::disarm: not while !ap.land_complete
    position_modes = frozenset({Mode.GUIDED, Mode.HOLD, Mode.RTL, Mode.BRAKE})  # requires_GPS()

    def base_mode_flags(self, mode: Mode) -> int:
        # GCS_MAVLINK_Copter::base_mode: STABILIZE always, GUIDED for the navigating modes,
        # MANUAL_INPUT always, CUSTOM_MODE always (AUTO never).
        flags = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED | MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if mode in (Mode.GUIDED, Mode.TAKEOFF, Mode.HOLD, Mode.RTL, Mode.RTL_LAND, Mode.BRAKE):
            flags |= MAV_MODE_FLAG_GUIDED_ENABLED
        return flags

    def decode_set_mode(self, custom_mode: int):
        want = self._BY_NUMBER.get(custom_mode)
        if want is not None:
            return want
        name = ARDUCOPTER_MODES.get(custom_mode)
        if name is None:
            return ModeRefusal(MAV_RESULT_FAILED, f"No such mode {custom_mode}")
        return ModeRefusal(MAV_RESULT_FAILED, f"Mode change to {name} failed: not implemented by the "
                                              f"bundled vehicle (flies {', '.join(sorted(self._names()))})")

    def _names(self):
        return {self.mode_name(m) for m in self._BY_NUMBER.values()}

    def decode_do_set_mode(self, p: tuple):
        number = _as_int(p[1])
        if number is None:
            return None
        return self.decode_set_mode(number)

    no_custom_flag_text = "Mode change denied: set MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and a Copter mode number"
    do_set_mode_usage_text = ("Mode change denied: base mode {p0} and Copter mode number {p1} "
                              "must be whole numbers")

    def mode_refused_text(self, mode: Mode, reason: str) -> str:
        return f"Mode change to {self.mode_name(mode)} failed: {reason}"

    def thrust_meaning(self, thrust: float, params: dict) -> tuple[float, float]:
        """ArduCopter: thrust is thrust only with GUID_OPTIONS bit 3; otherwise 0.5 holds the
        altitude, 1 climbs at WPNAV_SPEED_UP and 0 descends at WPNAV_SPEED_DN, linearly."""
        if int(params["GUID_OPTIONS"]) & GUID_OPTIONS_THRUST_AS_THRUST:
            return thrust, NAN
        t = min(1.0, max(0.0, thrust))
        if t > 0.5:
            climb = (t - 0.5) * 2.0 * params["WPNAV_SPEED_UP"] * 0.01
        elif t < 0.5:
            climb = -(0.5 - t) * 2.0 * params["WPNAV_SPEED_DN"] * 0.01
        else:
            climb = 0.0
        return NAN, climb

    def thrust_angle_boost(self, params: dict) -> bool:
        """ArduCopter sends GUIDED's thrust through set_throttle_out(thrust, apply_angle_boost=
        true): divided by cos(target tilt) unless ATC_ANGLE_BOOST = 0."""
        return params["ATC_ANGLE_BOOST"] >= 0.5

    def land_speed_m_s(self, height_m, params):
        """mode.cpp land_run_vertical_control: LAND_SPEED below LAND_ALT_LOW; above, a square-root
        approach to LAND_ALT_LOW capped at LAND_SPEED_HIGH (0: WPNAV_SPEED_DN), never slower
        than LAND_SPEED."""
        slow = abs(params["LAND_SPEED"]) * 0.01
        high = params["LAND_SPEED_HIGH"] or params["WPNAV_SPEED_DN"]
        fast = max(slow, abs(high) * 0.01)
        error = height_m - max(params["LAND_ALT_LOW"], 100.0) * 0.01
        return min(fast, max(slow, sqrt_controller(error, LAND_POS_Z_P, LAND_ACCEL_Z_M_S2)))

    def pilot_climb_m_s(self, rc_throttle, params):
        """Attitude.cpp get_pilot_desired_climb_rate: a dead band of THR_DZ around mid stick;
        below it down to PILOT_SPEED_DN (0: PILOT_SPEED_UP) at minimum, above it up to
        PILOT_SPEED_UP at full."""
        up = abs(params["PILOT_SPEED_UP"]) * 0.01
        dn = abs(params["PILOT_SPEED_DN"] or params["PILOT_SPEED_UP"]) * 0.01
        lo, hi = 0.5 - THR_DZ, 0.5 + THR_DZ
        if rc_throttle < lo:
            return -dn * (lo - rc_throttle) / lo
        if rc_throttle > hi:
            return up * (rc_throttle - hi) / (1.0 - hi)
        return 0.0

    def not_ready_text(self, fraction):
        # ArduPilot's pre-arm checks, sent every 30 s while they fail (AP_Arming)
        if fraction < 2.0 / 3.0:
            return "PreArm: GPS 1: Bad fix"
        return "PreArm: Need Position Estimate"

    def auto_disarm_after_s(self, mode, took_off, params):
        if mode in self.landing_modes:
            return LAND_DETECTOR_TRIGGER_S  # LAND (and RTL's landing) disarm on touchdown
        if mode is Mode.TAKEOFF:
            return None
        t = params["DISARM_DELAY"]  # landed, throttle low, in any other mode (0: never)
        return t if t > 0.0 else None


def _as_int(v) -> int | None:
    """A command parameter that must be a whole number, or None (NaN, inf, fractional)."""
    if not math.isfinite(v) or v != round(v) or abs(v) > 2 ** 31:
        return None
    return int(v)


PX4 = PX4Personality()
ARDUPILOT = ArduPilotPersonality()
PERSONALITIES = {p.name: p for p in (PX4, ARDUPILOT)}


def personality(name: str) -> Personality:
    try:
        return PERSONALITIES[name]
    except KeyError:
        raise ValueError(f"unknown autopilot {name!r}; valid: {', '.join(PERSONALITIES)}") from None
