"""Autopilot profiles: everything the mission needs to know that differs between PX4 and
ArduPilot (ArduCopter): mode numbers, the mode to arm in, how to take off, parameter names,
what thrust means and what must be set for it, whether offboard needs a setpoint stream.
`profile_for` picks one from the heartbeat.

ArduCopter 4.2+: GUIDED is the offboard mode; SET_ATTITUDE_TARGET's thrust is a climb rate
unless GUID_OPTIONS bit 3 is set, which preflight checks and, with `allow_param_write`, sets and
reads back; otherwise the flight stops before arming with Outcome.NOT_CONFIGURED, naming the
parameter.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from pymavlink.dialects.v20 import common as mavlink2

from quadlink.companion.messages import command_long, reposition


class AutopilotProfile(Protocol):
    """What the mission, the loop set-up and identification may ask of an autopilot's profile
    (as `Personality` is on the vehicle's side): one home for every quirk. PX4Profile and
    ArduPilotProfile implement it; tests/test_autopilot_profile.py checks that both have every
    member."""

    name: str
    hover_thrust_param: str          # the hover thrust parameter (normalised)
    offboard_loss_param: str         # the offboard-loss timeout parameter [s]
    takeoff_alt_param: str | None    # written before arming when NAV_TAKEOFF does not carry it
    thrust_semantics: str
    config_params: tuple             # read in preflight besides the two above
    rate_limit_params: tuple         # the rate loop's limits, roll, pitch, yaw [deg/s]
    # the input shaping's acceleration limits, roll, pitch, yaw [centi-deg/s^2, 0: off] that
    # slew a rate setpoint before the rate loop (identification models them), and the switch
    # that turns that shaping on (None: always on, or no shaping)
    rate_accel_params: tuple
    rate_shaping_switch: str | None
    attitude_gain_params: tuple
    attitude_gain_default: float
    attitude_rates: str              # "lead" or "body": what an attitude setpoint's rates do
    offboard_needs_stream: bool
    torque_setpoints: bool
    hold_by_position_target: bool
    hold_reposition: bool
    # A heartbeat this soon after the accepted switch to offboard may have been composed
    # before it: it does not end the flight, the next one decides [s].
    stale_heartbeat_s: float

    def mode_name(self, hb) -> str: ...
    def is_offboard(self, hb) -> bool: ...
    def is_hold(self, hb) -> bool: ...
    def is_takeoff(self, hb) -> bool: ...
    def set_offboard(self, target): ...
    def set_hold(self, target): ...
    def arm(self, target, arm: bool): ...
    def takeoff(self, target, alt_m: float): ...
    def land(self, target): ...
    def setpoint_refusal(self, level: str, version) -> str | None: ...
    def arm_mode(self, target): ...
    def is_arm_mode(self, hb) -> bool: ...
    def thrust_fix(self, params: dict): ...
    def thrust_angle_boost(self, params: dict) -> bool: ...
    def clock_setpoint(self, target): ...


@dataclass(frozen=True)
class PX4Profile:
    """PX4: custom_mode = main_mode << 16 | sub_mode << 24 (px4_custom_mode.h); thrust in
    SET_ATTITUDE_TARGET is normalized collective thrust in [0, 1]; takeoff altitude comes from
    MIS_TAKEOFF_ALT (metres above home) when NAV_TAKEOFF's altitude is NaN."""

    name: str = "PX4"
    hover_thrust_param: str = "MPC_THR_HOVER"
    offboard_loss_param: str = "COM_OF_LOSS_T"
    # NAV_TAKEOFF climbs to it; written and confirmed in preflight (quadlink.companion.params)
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

    def hold_here(self, target, global_position):
        """Hold at this GLOBAL_POSITION_INT (None: where the vehicle is when PX4 reads it)."""
        gp = global_position
        if gp is None:
            return reposition(target, None, None, math.nan)
        return reposition(target, gp.lat, gp.lon, gp.alt * 1e-3)

    def takeoff(self, target, alt_m: float):
        nan = math.nan
        return command_long(target, mavlink2.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, nan, nan, nan, nan)

    def land(self, target):
        nan = math.nan
        return command_long(target, mavlink2.MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0, nan, nan, nan, nan)

    # What differs from ArduPilot (see ArduPilotProfile)
    # The autopilot's own body-rate limits, named when the companion uses its fallback
    # instead (it reads none of them: their meaning under offboard rates differs by version).
    rate_limit_params: tuple = ("MC_ROLLRATE_MAX", "MC_PITCHRATE_MAX", "MC_YAWRATE_MAX")
    rate_accel_params: tuple = ()  # PX4's rate controller takes the setpoint as it comes
    rate_shaping_switch: str | None = None
    config_params: tuple = ()  # read in preflight besides the hover-thrust and loss parameters
    # The attitude loop's P gains [1/s] (mc_att_control: rate_sp = K e, and SET_ATTITUDE_TARGET's
    # roll and pitch rates are dropped when it has an attitude): attitude setpoints are led
    # by their rate over them (quadlink.companion.setpoints). Read with attitude setpoints.
    attitude_gain_params: tuple = ("MC_ROLL_P", "MC_PITCH_P")
    attitude_gain_default: float = 6.5  # PX4's MC_ROLL_P and MC_PITCH_P defaults
    # How an attitude setpoint carries its rate: "lead" (in the attitude, over the gains above;
    # the yaw rate as the yaw feed-forward) or "body" (the three body rates as a feed-forward)
    attitude_rates: str = "lead"
    # PX4 refuses OFFBOARD without a setpoint stream and leaves it (failsafe) when the stream
    # stops: stream before the request and until Hold is confirmed.
    offboard_needs_stream: bool = True
    torque_setpoints: bool = True  # SET_ACTUATOR_CONTROL_TARGET (the bundled vehicle; PX4 < 1.14)
    # Hold is a mode of its own: PX4 Hold (AUTO.LOITER) brakes and hovers with no pilot input
    # needed (a moved stick would switch to Position; without a radio none moves). A position
    # target in OFFBOARD, set where the trajectory ended, is passed at the helix's speed and
    # flown back to (1.6 m in PX4 1.15.4 SITL): the hold is not where the vehicle stopped.
    hold_by_position_target: bool = False
    # Hold aims at a braking point PX4 predicts from the speed on entry (navigator
    # calculate_breaking_stop), not where the vehicle comes to rest: it creeps on to it
    # (0.6-0.8 m in SITL). Once braked, MAV_CMD_DO_REPOSITION moves Hold's target to where the
    # vehicle is (navigator: a reposition in Hold with a latitude/longitude loiters there).
    hold_reposition: bool = True
    # PX4 can put a heartbeat on the wire just after its accepted OFFBOARD ack that still names
    # the old mode (measured: LOITER 8 ms after the ack)
    stale_heartbeat_s: float = 0.25
    TORQUE_REMOVED_IN = (1, 14)  # PX4 v1.14 removed SET_ACTUATOR_CONTROL_TARGET

    def setpoint_refusal(self, level: str, version) -> str | None:
        """Why this autopilot version takes no setpoints of this level, or None."""
        if level == "torque" and version is not None and version.known and version.at_least(*self.TORQUE_REMOVED_IN):
            return (f"--setpoint torque: {self.name} v{version} has no SET_ACTUATOR_CONTROL_TARGET input "
                    f"(removed in v{self.TORQUE_REMOVED_IN[0]}.{self.TORQUE_REMOVED_IN[1]}): use --setpoint rates "
                    f"or attitude")
        return None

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
    rate. Hold: GUIDED with a position target (hold_by_position_target), or BRAKE (17); never
    LOITER, which reads the pilot's throttle. Land is LAND (9): it disarms on touchdown."""

    name: str = "ArduPilot"
    hover_thrust_param: str = "MOT_THST_HOVER"
    takeoff_alt_param: str | None = None  # NAV_TAKEOFF's param7 is the altitude
    offboard_loss_param: str = "GUID_TIMEOUT"
    thrust_semantics: str = ("normalized collective thrust T in [0, 1], F = T * F_max, once "
                             "GUID_OPTIONS bit 3 is set (otherwise ArduCopter reads a climb rate)")
    config_params: tuple = ("GUID_OPTIONS", "ATC_ANGLE_BOOST")
    # ArduCopter 4.5+ takes the three FRD body rates [rad/s] beside an attitude as its
    # feed-forward (GCS_Mavlink.cpp handle_message_set_attitude_target -> ModeGuided::set_angle
    # -> AC_AttitudeControl::input_quaternion), all three or none (a partial set stops GUIDED):
    # type_mask 0, nothing led, no gains read. (4.2-4.4 read them in the earth frame: PR 24568.)
    attitude_rates: str = "body"
    attitude_gain_params: tuple = ()
    attitude_gain_default: float = math.nan
    # ArduCopter's own rate limits [deg/s, 0: none]; copter.parm leaves them at 0
    rate_limit_params: tuple = ("ATC_RATE_R_MAX", "ATC_RATE_P_MAX", "ATC_RATE_Y_MAX")
    # GUIDED's body rates go through input_shaping_ang_vel (AC_AttitudeControl.cpp
    # input_rate_bf_roll_pitch_yaw_rads) when ATC_RATE_FF_ENAB is set: slewed at these
    # accelerations (defaults 110000, 110000, 27000 centi-deg/s^2) before the rate PIDs
    rate_accel_params: tuple = ("ATC_ACCEL_R_MAX", "ATC_ACCEL_P_MAX", "ATC_ACCEL_Y_MAX")
    rate_shaping_switch: str | None = "ATC_RATE_FF_ENAB"
    offboard_needs_stream: bool = False  # GUIDED keeps the last setpoint for GUID_TIMEOUT
    torque_setpoints: bool = False
    # LOITER and ALT_HOLD read the pilot's throttle: with no pilot (RC throttle at minimum) they
    # descend as fast as allowed. The hold stays in GUIDED with a position target where the
    # vehicle is; BRAKE (pilot input ignored) is the hold asked for when the link is in doubt.
    hold_by_position_target: bool = True
    hold_reposition: bool = False  # the position target is where the vehicle is
    # Not measured on ArduCopter: the same grace as PX4's, as before it had a home of its own
    stale_heartbeat_s: float = 0.25

    MODE_NAMES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER",
                  6: "RTL", 7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP",
                  15: "AUTOTUNE", 16: "POSHOLD", 17: "BRAKE", 18: "THROW", 19: "AVOID_ADSB",
                  20: "GUIDED_NOGPS", 21: "SMART_RTL", 22: "FLOWHOLD", 23: "FOLLOW", 24: "ZIGZAG",
                  25: "SYSTEMID", 26: "AUTOROTATE", 27: "AUTO_RTL", 28: "TURTLE"}
    GUIDED, LOITER, LAND, BRAKE, GUIDED_NOGPS = 4, 5, 9, 17, 20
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
        return hb.custom_mode in (self.GUIDED, self.BRAKE)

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
        return self._set_mode(target, self.BRAKE)

    def setpoint_refusal(self, level: str, version) -> str | None:
        return None  # torque is refused from torque_setpoints already

    def arm_mode(self, target):
        return self._set_mode(target, self.GUIDED)

    def is_arm_mode(self, hb) -> bool:
        return hb.custom_mode == self.GUIDED

    def arm(self, target, arm: bool):
        return command_long(target, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0)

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


def profile_for(autopilot: int, vehicle_type: int | None = None) -> AutopilotProfile:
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
