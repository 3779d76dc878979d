"""The MAVLink command protocol as the mission speaks it: one command in flight at a time,
resent (with the confirmation counter raised) until acknowledged or the attempts run out;
every answer is kept so that a phase can ask how its command fared."""
from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from quadlink.companion.actions import Notice, Send
from quadlink.companion.messages import command_name, result_name
from quadlink.companion.missionconfig import OPTIONAL_PARAMS
from quadlink.companion.outcome import Outcome


@dataclass
class Pending:
    """A command or parameter request awaiting its answer, resent until answered."""

    key: object
    msg: object
    last_sent: float
    attempts: int = 1


class Commands:
    """`emit(action)` is the mission's output; `tel` its Telemetry (the autopilot's recent
    warnings explain a refusal)."""

    def __init__(self, retry_s: float, attempts: int, tel, emit):
        self.retry_s = retry_s
        self.attempts = attempts
        self.tel = tel
        self._emit = emit
        self.pending: Pending | None = None  # at most one command in flight
        self.done: dict[int, int] = {}  # command id -> MAV_RESULT of the last ack
        self.failed: dict[int, str] = {}  # command id -> why it failed
        self.unanswered: set[int] = set()  # ... of those, the ones never acknowledged
        self.last_unanswered = False

    def request(self, now: float, key, msg) -> None:
        """Send `msg` as the phase's command, forgetting any earlier answer to it."""
        self.done.pop(key, None)
        self.failed.pop(key, None)
        self.unanswered.discard(key)
        self.pending = Pending(key, msg, now)
        self._emit(Send(msg))

    def on_ack(self, msg, now: float) -> None:
        self.done[msg.command] = msg.result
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
            self.failed[msg.command] = why
        c = self.pending
        if c is not None and c.key == msg.command and msg.result != mavlink2.MAV_RESULT_IN_PROGRESS:
            self.pending = None

    def resend(self, now: float) -> None:
        c = self.pending
        if c is None or now - c.last_sent < self.retry_s:
            return
        if c.attempts >= self.attempts:
            self.pending = None
            self.failed[c.key] = f"{command_name(c.key)}: no answer after {c.attempts} attempts"
            self.unanswered.add(c.key)
            return
        c.attempts += 1
        c.last_sent = now
        m = c.msg
        if m.get_type() == "COMMAND_LONG":  # a retransmission says so (MAVLink command protocol)
            m = mavlink2.MAVLink_command_long_message(
                m.target_system, m.target_component, m.command, min(255, c.attempts - 1),
                m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        self._emit(Send(m))

    def result(self, key) -> tuple[bool | None, str]:
        """(True, "") accepted, (False, why) refused or unanswered, (None, "") still waiting."""
        if key in self.failed:
            self.last_unanswered = key in self.unanswered
            self.unanswered.discard(key)
            return False, self.failed.pop(key)
        if self.done.get(key) == mavlink2.MAV_RESULT_ACCEPTED:
            return True, ""
        return None, ""

    def refusal(self) -> Outcome:
        """An acknowledged refusal is REFUSED; a command never answered is ABORTED."""
        return Outcome.ABORTED if self.last_unanswered else Outcome.REFUSED

    def refused_word(self) -> str:
        return "not answered" if self.last_unanswered else "refused"
