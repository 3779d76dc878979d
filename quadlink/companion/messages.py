"""MAVLink messages the companion builds (pymavlink's codec; `common` dialect), and names for
the numbers in the answers."""
from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2


@dataclass(frozen=True, slots=True)
class Target:
    sysid: int = 1
    compid: int = 1


def command_long(target: Target, command: int, p1=0.0, p2=0.0, p3=0.0, p4=0.0, p5=0.0, p6=0.0,
                 p7=0.0, confirmation: int = 0):
    return mavlink2.MAVLink_command_long_message(target.sysid, target.compid, command, confirmation,
                                                 p1, p2, p3, p4, p5, p6, p7)


def reposition(target: Target, lat_e7: int | None, lon_e7: int | None, alt_amsl_m: float):
    """MAV_CMD_DO_REPOSITION as COMMAND_INT (a float parameter would round a latitude to
    decimetres): hold at this point, or with None / NaN where the vehicle is now. param2 = 1
    (MAV_DO_REPOSITION_FLAGS_CHANGE_MODE): PX4 refuses the command without it. Frame
    MAV_FRAME_GLOBAL_INT: the same frame as MAV_FRAME_GLOBAL (the spec's newer name for it in
    COMMAND_INT), but PX4 main (1.18 dev) answers any other UNSUPPORTED_MAV_FRAME."""
    unset = 0x7FFFFFFF  # INT32_MAX: "no latitude/longitude" (COMMAND_INT)
    return mavlink2.MAVLink_command_int_message(
        target.sysid, target.compid, mavlink2.MAV_FRAME_GLOBAL_INT, mavlink2.MAV_CMD_DO_REPOSITION, 0, 0,
        -1.0, float(mavlink2.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE), 0.0, math.nan,
        unset if lat_e7 is None else int(lat_e7), unset if lon_e7 is None else int(lon_e7), float(alt_amsl_m))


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


# MAV_RESULT values newer than pymavlink's common.xml (which calls 9 its ENUM_END)
NEWER_RESULTS = {6: "CANCELLED", 9: "COMMAND_UNSUPPORTED_MAV_FRAME"}


def result_name(result: int) -> str:
    if result in NEWER_RESULTS:
        return NEWER_RESULTS[result]
    e = mavlink2.enums["MAV_RESULT"].get(result)
    return e.name.replace("MAV_RESULT_", "") if e else str(result)


def param_id(msg) -> str:
    pid = msg.param_id
    if isinstance(pid, bytes):
        pid = pid.decode(errors="replace")
    return pid.rstrip("\x00")


def request_message(target: Target, msg_id: int):
    return command_long(target, mavlink2.MAV_CMD_REQUEST_MESSAGE, msg_id)


# SET_POSITION_TARGET_LOCAL_NED: position and yaw only (velocity, acceleration, yaw rate ignored)
POSITION_ONLY = (mavlink2.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink2.POSITION_TARGET_TYPEMASK_VY_IGNORE
                 | mavlink2.POSITION_TARGET_TYPEMASK_VZ_IGNORE | mavlink2.POSITION_TARGET_TYPEMASK_AX_IGNORE
                 | mavlink2.POSITION_TARGET_TYPEMASK_AY_IGNORE | mavlink2.POSITION_TARGET_TYPEMASK_AZ_IGNORE
                 | mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)


def position_target(target: Target, north_m: float, east_m: float, down_m: float, yaw_ned_rad: float):
    """Hold this point of the autopilot's local frame (the frame of its LOCAL_POSITION_NED)."""
    return mavlink2.MAVLink_set_position_target_local_ned_message(
        0, target.sysid, target.compid, mavlink2.MAV_FRAME_LOCAL_NED, POSITION_ONLY,
        north_m, east_m, down_m, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, yaw_ned_rad, 0.0)
