"""The autopilot's boot clock, watched for a restart. Sans-I/O: messages and `now` in.

Only the autopilot's component is watched (each component of a system has its own clock).

After a brown-out an autopilot's heartbeats stop, then come back with `time_boot_ms` counting
from zero again. Telemetry from before and after that is not one timeline: a controller fed
both would differentiate across the jump, and the autopilot behind the new samples is
disarmed, in its default mode, with its streams and parameters back at their defaults. So
the watch latches a `Restart` the first time the clock goes backwards further than
reordering explains, and from then on nothing more of that system is believed.

What "further than reordering explains" means: a timed message (one with `time_boot_ms`)
more than `reorder_window_ms` older than the newest seen, or older at all after the system
sent no timed message for `silence_s` (a jittery link reorders neighbours, not across a
silence).

A heartbeat carries no clock, and the restarted autopilot's first heartbeat ("disarmed,
not in offboard") may well arrive before its first timed message. So a heartbeat that comes
after a silence of `silence_s` is held until the next timed message shows whether the
clock went on (then it is released, in order) or restarted (then it is dropped). A held
heartbeat older than `hold_max_s` is released with the next message whatever it is, so a
vehicle that stops streaming telemetry is not made to look silent.

`time_boot_ms` is a uint32 of milliseconds and wraps after 49.7 days; a jump from the last
ten minutes before the wrap to the first ten after it is the wrap, not a restart.

Setpoint echoes (ATTITUDE_TARGET, POSITION_TARGET_*) are not clock samples: PX4 stamps them
with the time the setpoint was last published, which under body-rate setpoints stays at the
last attitude setpoint before offboard, seconds old. They are believed but not watched.
"""
from __future__ import annotations

import dataclasses

REORDER_WINDOW_MS = 1000
SILENCE_S = 0.25
HOLD_MAX_S = 1.5
_WRAP_MS = 1 << 32
_WRAP_MARGIN_MS = 600_000
# Stamped with when the setpoint was made, not when sent: PX4 repeats its last attitude
# setpoint's time in ATTITUDE_TARGET while rate setpoints fly.
UNCLOCKED = frozenset({"ATTITUDE_TARGET", "POSITION_TARGET_LOCAL_NED", "POSITION_TARGET_GLOBAL_INT"})


@dataclasses.dataclass(frozen=True, slots=True)
class Restart:
    """The autopilot restarted: its boot clock went from `before_ms` back to `after_ms`."""

    before_ms: int
    after_ms: int
    message_type: str
    silence_s: float            # how long the system had been silent before it

    @property
    def reason(self) -> str:
        return (f"the autopilot restarted: its boot clock went back from {self.before_ms / 1e3:.3f} s "
                f"to {self.after_ms / 1e3:.3f} s ({self.message_type}, after {self.silence_s:.2f} s "
                f"of silence); its telemetry is a new timeline and it has lost its flight state. "
                f"Stopped streaming, asked for hold and land")


class BootWatch:
    """Feed every message of the link (`feed(msg, now)`); believe what it returns."""

    def __init__(self, sysid: int, compid: int | None = None, *,
                 reorder_window_ms: int = REORDER_WINDOW_MS, silence_s: float = SILENCE_S,
                 hold_max_s: float = HOLD_MAX_S):
        self.sysid = sysid
        self.compid = compid        # None: every component of the system (one clock)
        self.reorder_window_ms = int(reorder_window_ms)
        self.silence_s = float(silence_s)
        self.hold_max_s = float(hold_max_s)
        self.restart: Restart | None = None
        self.dropped = 0             # messages of the system not believed after the restart
        self._newest_ms: int | None = None   # unwrapped
        self._last_rx: float | None = None      # any message of the system
        self._last_timed: float | None = None   # a message with time_boot_ms
        self._held: list = []        # heartbeats after a silence, waiting for a timed message
        self._held_t: float | None = None

    def feed(self, msg, now: float) -> list:
        """The messages to believe now, in order: `msg` and any heartbeat released by it;
        nothing while a heartbeat waits, or once the autopilot has restarted."""
        if msg.get_srcSystem() != self.sysid:
            return [msg]
        if self.compid is not None and msg.get_srcComponent() != self.compid:
            # Another component (a camera, a gimbal) boots on its own clock: not watched, and
            # not believed once the autopilot it belongs with has restarted.
            if self.restart is not None:
                self.dropped += 1
                return []
            return [msg]
        if self.restart is not None:
            self.dropped += 1
            return []
        silence = 0.0 if self._last_rx is None else now - self._last_rx
        self._last_rx = now
        t_ms = getattr(msg, "time_boot_ms", None)
        if t_ms is None or msg.get_type() in UNCLOCKED:
            return self._untimed(msg, now, silence)
        silence = 0.0 if self._last_timed is None else now - self._last_timed
        self._last_timed = now
        t = self._unwrap(int(t_ms))
        newest = self._newest_ms
        if newest is not None and (t + self.reorder_window_ms < newest
                                   or (t < newest and silence >= self.silence_s)):
            self.restart = Restart(newest % _WRAP_MS, int(t_ms), msg.get_type(), silence)
            self.dropped += 1 + len(self._held)
            self._held = []
            return []
        self._newest_ms = t if newest is None else max(newest, t)
        out, self._held = self._held + [msg], []
        return out

    def _untimed(self, msg, now: float, silence: float) -> list:
        if self._held:
            if now - self._held_t < self.hold_max_s:
                if msg.get_type() == "HEARTBEAT":
                    self._held.append(msg)
                    return []
                return [msg]
            out, self._held = self._held + [msg], []
            return out
        if (msg.get_type() == "HEARTBEAT" and self._newest_ms is not None
                and silence >= self.silence_s):
            self._held, self._held_t = [msg], now
            return []
        return [msg]

    def _unwrap(self, t_ms: int) -> int:
        """`t_ms` on the newest message's side of a wrap (a straggler from before a wrap
        stays before it)."""
        newest = self._newest_ms
        if newest is None:
            return t_ms
        epoch, low = divmod(newest, _WRAP_MS)
        if low > _WRAP_MS - _WRAP_MARGIN_MS and t_ms < _WRAP_MARGIN_MS:
            epoch += 1
        elif low < _WRAP_MARGIN_MS and t_ms > _WRAP_MS - _WRAP_MARGIN_MS and epoch > 0:
            epoch -= 1
        return t_ms + epoch * _WRAP_MS
