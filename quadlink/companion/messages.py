"""MAVLink messages the companion builds (pymavlink's codec; `common` dialect), and names for
the numbers in the answers."""
from __future__ import annotations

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


def param_id(msg) -> str:
    pid = msg.param_id
    if isinstance(pid, bytes):
        pid = pid.decode(errors="replace")
    return pid.rstrip("\x00")
