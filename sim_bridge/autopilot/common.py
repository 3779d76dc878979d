"""What the autopilot's collaborators share: the vehicle state they are fed, the outbox
they answer through, the counters, the named errors and the small parsing helpers.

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

from .. import inner  # noqa: E402
from ..personality import Mode  # noqa: E402

NAN = float("nan")
STATUSTEXT_LEN = 50
SETPOINT_MSG_TYPES = frozenset({"SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED",
                                "SET_ACTUATOR_CONTROL_TARGET"})

SEV_CRITICAL, SEV_WARNING, SEV_NOTICE, SEV_INFO = (mavlink.MAV_SEVERITY_CRITICAL, mavlink.MAV_SEVERITY_WARNING,
                                                   mavlink.MAV_SEVERITY_NOTICE, mavlink.MAV_SEVERITY_INFO)
ACCEPTED, DENIED, UNSUPPORTED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_UNSUPPORTED
UNSUPPORTED_FRAME = 9  # MAV_RESULT_COMMAND_UNSUPPORTED_MAV_FRAME (newer than pymavlink's common.xml)
TEMP_REJECTED, FAILED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED, mavlink.MAV_RESULT_FAILED


class IllegalTransition(RuntimeError):
    """An event was fired in a mode whose row of the transition table does not have it."""

    def __init__(self, mode: Mode, event):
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
class NedView:
    """The state in MAVLink's frames, computed once per telemetry batch."""

    pos: tuple
    vel: tuple
    euler: tuple
    q: tuple
    rate_frd: tuple

    @staticmethod
    def of(s: VehicleState) -> "NedView":
        x = s.x
        e_nwu = (x[6], x[7], x[8])
        rate_flu = frames.euler_rates_to_body_rates(e_nwu, (x[9], x[10], x[11]))
        return NedView(frames.nwu_to_ned((x[0], x[1], x[2])), frames.nwu_to_ned((x[3], x[4], x[5])),
                       frames.euler_nwu_to_ned(e_nwu), frames.quat_nwu_to_ned(frames.euler_to_quat(e_nwu)),
                       frames.flu_to_frd(rate_flu))


@dataclass
class AutopilotStats:
    setpoints_accepted: int = 0
    setpoints_rejected: int = 0
    commands: int = 0
    commands_unsupported: int = 0
    ignored_messages: int = 0
    statustexts: int = 0
    not_for_us: int = 0          # commands, setpoints, param writes addressed to another system


class Outbox:
    """What the autopilot has to send: (link, message) pairs, link None = every link."""

    def __init__(self, stats: AutopilotStats):
        self.stats = stats
        self._items: list = []
        self._statustext_id = 0

    def drain(self) -> list:
        out, self._items = self._items, []
        return out

    def send(self, msg, link=None) -> None:
        self._items.append((link, msg))

    def statustext(self, severity: int, text: str) -> None:
        """To every link; longer than 50 characters: MAVLink 2 chunks (id, chunk_seq)."""
        self.stats.statustexts += 1
        data = text.encode("utf-8", "replace")
        if len(data) <= STATUSTEXT_LEN:
            self.send(mavlink.MAVLink_statustext_message(severity, data))
            return
        self._statustext_id = self._statustext_id % 65535 + 1
        chunks = [data[i:i + STATUSTEXT_LEN] for i in range(0, len(data), STATUSTEXT_LEN)]
        if len(chunks[-1]) == STATUSTEXT_LEN:
            chunks.append(b"")  # the last chunk must be short (or NUL-terminated)
        for seq, chunk in enumerate(chunks):
            self.send(mavlink.MAVLink_statustext_message(severity, chunk, self._statustext_id, seq))

    def ack(self, msg, link, command: int, result: int, text: str | None = None,
            severity: int = SEV_CRITICAL) -> None:
        """COMMAND_ACK to the sender of `msg` (and a STATUSTEXT saying why, if `text`)."""
        if text:
            self.statustext(severity, text)
        self.send(mavlink.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(),
                                                      msg.get_srcComponent()), link)


def param_name(pid) -> str:
    if isinstance(pid, bytes):
        pid = pid.decode("ascii", "replace")
    return pid.split("\x00", 1)[0].strip()


def as_int(v) -> int | None:
    """A command parameter that must be a whole number, or None (NaN, inf, fractional)."""
    if not math.isfinite(v) or v != round(v) or abs(v) > 2 ** 31:
        return None
    return int(v)


def check_vec(what: str, v, limit: float, unit: str) -> None:
    for c in v:
        if not math.isfinite(c):
            raise SetpointRejected(f"non-finite {what} {tuple(v)}")
        if abs(c) > limit:
            raise SetpointRejected(f"{what} {c:g} beyond +-{limit:g} {unit}".rstrip())


def i16(v: float) -> int:
    return max(-32768, min(32767, int(round(v))))
