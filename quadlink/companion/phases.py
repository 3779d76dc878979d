"""The mission's phases and the one table of the events that move between them.

    PREFLIGHT --ready_on_ground--> ARMING --armed--> TAKEOFF --at_altitude--> PRIMING
    PREFLIGHT --ready_in_air--> PRIMING (already flying: skip arm and takeoff)
    PRIMING --primed--> OFFBOARD_REQUEST --offboard--> TRACKING --trajectory_done--> HOLD_REQUEST
    HOLD_REQUEST --holding / hold_failed--> HOLDING / LANDING; HOLDING --hold_done--> LANDING
    LANDING --landed--> DISARMING --disarmed--> DONE   (LANDING --disarmed--> DONE: auto-disarm)
    any airborne phase --abort--> HOLD_REQUEST (or LANDING from HOLDING), so that whatever
    happens (Ctrl-C, refusal, timeout, controller fault) the vehicle is handed to hold and landed.
    any phase --link_lost / took_over / give_up--> DONE.

Anything else raises `IllegalTransition`.
"""
from __future__ import annotations

import enum


class Phase(enum.Enum):
    PREFLIGHT = "preflight"
    ARMING = "arming"
    TAKEOFF = "takeoff"
    PRIMING = "priming"
    OFFBOARD_REQUEST = "offboard-request"
    TRACKING = "tracking"
    HOLD_REQUEST = "hold-request"
    HOLDING = "holding"
    LANDING = "landing"
    DISARMING = "disarming"
    DONE = "done"


P = Phase
AIRBORNE_ABORT = {P.TAKEOFF: P.HOLD_REQUEST, P.PRIMING: P.HOLD_REQUEST,
                  P.OFFBOARD_REQUEST: P.HOLD_REQUEST, P.TRACKING: P.HOLD_REQUEST,
                  P.HOLD_REQUEST: P.HOLD_REQUEST, P.HOLDING: P.LANDING, P.LANDING: P.LANDING}

TRANSITIONS: dict[tuple[Phase, str], Phase] = {
    (P.PREFLIGHT, "ready_on_ground"): P.ARMING,
    (P.PREFLIGHT, "ready_in_air"): P.PRIMING,
    (P.ARMING, "armed"): P.TAKEOFF,
    (P.TAKEOFF, "at_altitude"): P.PRIMING,
    (P.PRIMING, "primed"): P.OFFBOARD_REQUEST,
    (P.OFFBOARD_REQUEST, "offboard"): P.TRACKING,
    (P.TRACKING, "trajectory_done"): P.HOLD_REQUEST,
    (P.HOLD_REQUEST, "holding"): P.HOLDING,
    (P.HOLD_REQUEST, "hold_failed"): P.LANDING,
    (P.HOLDING, "hold_done"): P.LANDING,
    (P.LANDING, "landed"): P.DISARMING,
    (P.LANDING, "disarmed"): P.DONE,
    (P.DISARMING, "disarmed"): P.DONE,
    (P.DISARMING, "disarm_failed"): P.DONE,
    # aborts: on the ground stop; armed on the ground disarm; in the air hold then land
    (P.PREFLIGHT, "abort"): P.DONE,
    (P.ARMING, "abort"): P.DISARMING,
    (P.DISARMING, "abort"): P.DISARMING,
    **{(ph, "abort"): nxt for ph, nxt in AIRBORNE_ABORT.items()},
    **{(ph, ev): P.DONE for ph in Phase if ph is not P.DONE
       for ev in ("link_lost", "give_up")},
    (P.TRACKING, "took_over"): P.DONE,
    (P.OFFBOARD_REQUEST, "took_over"): P.DONE,
}


class IllegalTransition(RuntimeError):
    """An event that the table does not allow in the current phase (a bug, not a flight event)."""

    def __init__(self, phase: Phase, event: str):
        super().__init__(f"mission event {event!r} is not allowed in phase {phase.value!r}")
        self.phase, self.event = phase, event
