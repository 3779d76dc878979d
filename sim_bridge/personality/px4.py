"""The PX4 (v1.14/1.15) face: px4_custom_mode.h modes, commander's arming texts, the parameter
table with PX4 names, FlightTaskAuto's land speed."""
from __future__ import annotations

from ..vehicle_config import PX4_PARAM_DEFS
from .base import (MAV_AUTOPILOT_PX4, MAV_CMD_DO_SET_MODE, MAV_MODE_FLAG_AUTO_ENABLED,
                   MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MAV_MODE_FLAG_GUIDED_ENABLED,
                   MAV_MODE_FLAG_STABILIZE_ENABLED, MAV_RESULT_DENIED, MAV_RESULT_TEMPORARILY_REJECTED,
                   REQUEST_EVENT, _CAP_COMMAND_INT, _CAP_MAVLINK2, _CAP_PARAM_FLOAT,
                   _CAP_SET_ATTITUDE_TARGET, _CAP_SET_POSITION_TARGET_LOCAL_NED, Event, Mode,
                   ModeRefusal, Personality, _as_int, _mav)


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
    attitude_rates = "yaw"  # mavlink_receiver keeps yaw_sp_move_rate only
    takeoff_alt_relative = False
    takeoff_needs_armed = False
    reposition_mode = Mode.HOLD
    # PX4 (main, 1.18 dev: mavlink_receiver.cpp) takes a COMMAND_INT in MAV_FRAME_GLOBAL_INT only
    reposition_int_frames = (_mav.MAV_FRAME_GLOBAL_INT,)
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
        if took_off:  # COM_DISARM_LAND counts from when the land detector says landed
            t = params["COM_DISARM_LAND"]
            return t + params["LNDMC_TRIG_TIME"] if t >= 0.0 else None
        if mode is Mode.TAKEOFF:
            return None
        t = params["COM_DISARM_PRFLT"]
        return t if t >= 0.0 else None

    def land_detector_s(self, params):
        return params["LNDMC_TRIG_TIME"]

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
