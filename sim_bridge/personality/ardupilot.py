"""The ArduCopter (4.2 and newer) face: mode.h numbers, AP_Arming's texts, GCS_Mavlink's
thrust meaning, the parameter table with ArduPilot names, land and pilot-throttle rates.

An attitude setpoint's body rates are taken as ArduCopter 4.5+ takes them
(GCS_Mavlink.cpp handle_message_set_attitude_target -> ModeGuided::set_angle ->
AC_AttitudeControl::input_quaternion): FRD body rates, all three or none, fed forward by the
attitude loop, which advances the desired attitude by them between setpoints
(`attitude_rates = "body"`; sim_bridge.inner, sim_bridge.autopilot.setpoints)."""
from __future__ import annotations

import math

from ..vehicle_config import ARDUPILOT_PARAM_DEFS
from .base import (MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                   MAV_MODE_FLAG_GUIDED_ENABLED, MAV_MODE_FLAG_MANUAL_INPUT_ENABLED,
                   MAV_MODE_FLAG_STABILIZE_ENABLED, MAV_RESULT_FAILED, MAVLINK_MSG_ID_SET_MODE, NAN,
                   REQUEST_EVENT, _CAP_COMMAND_INT, _CAP_FLIGHT_TERMINATION, _CAP_MAVLINK2,
                   _CAP_MISSION_FLOAT, _CAP_MISSION_INT, _CAP_PARAM_FLOAT, _CAP_SET_ATTITUDE_TARGET,
                   _CAP_SET_POSITION_TARGET_LOCAL_NED, Event, Mode, ModeRefusal, Personality, _as_int)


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


_ARDUPILOT_ARM_TEXTS = {  # ArduPilot: "PreArm: " for pre-arm checks, "Arm: " for arm checks
    "crashed": "PreArm: Crashed ({crash}); reboot to reset",
    "mode": "Arm: {mode} mode not armable",
    "not_landed": "Arm: Not landed",
    "tilt": "Arm: Leaning {tilt:.0f} deg (ANGLE_MAX {limit:.0f} deg)",
    "battery": "PreArm: Battery 1 below minimum arming capacity ({pct:.0f} %)",
    "estimator": "{why}",
}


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
    attitude_rates = "body"  # GCS_Mavlink.cpp: all three body rates or none, then input_quaternion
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
    ready_text = "EKF3 IMU0 is using GPS"  # AP_NavEKF3, when the EKF starts using GPS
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
