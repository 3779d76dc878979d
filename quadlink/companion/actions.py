"""What the mission hands its caller (the actions) and what it asks the loop to stream."""
from __future__ import annotations

import enum
from dataclasses import dataclass

from quadlink.companion.outcome import Outcome


@dataclass(frozen=True, slots=True)
class Send:
    msg: object


@dataclass(frozen=True, slots=True)
class Notice:
    text: str
    level: str = "info"  # info | warn | error


@dataclass(frozen=True, slots=True)
class StartTrajectory:
    """Begin the trajectory now, anchored at this position and heading (NWU)."""

    t_s: float
    origin_w_m: tuple
    yaw0_rad: float


@dataclass(frozen=True, slots=True)
class StopTrajectory:
    """Freeze the reference where it is (hold that point) until the autopilot takes over."""

    t_s: float


@dataclass(frozen=True, slots=True)
class Finished:
    outcome: Outcome
    reason: str


class SetpointMode(enum.Enum):
    NONE = "none"  # send nothing (in lockstep the loop still sends neutral ones to step time)
    NEUTRAL = "neutral"  # level, zero rates, hover thrust: streaming before offboard starts
    TRACK = "track"  # the controller's output
    HOLD_POSITION = "hold-position"  # Mission.hold_msg: a position target where the hold began
