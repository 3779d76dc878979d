"""The hold and the touchdown as the autopilot's own telemetry shows them: how far the vehicle
strayed while holding after the trajectory (from where it had braked to a stop sideways), and
how fast it came down onto the ground. Fed
every loop tick; reported in the flight's metrics (`flight.hold`, `flight.touchdown`)."""
from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink2

from quadlink.companion.phases import Phase

TOUCHDOWN_BAND_M = 0.3  # descent speeds below this height above the take-off point count
HOLD_SETTLED_M_S = 0.2  # the hold is judged from where the vehicle has stopped moving sideways
_HOLD = (Phase.HOLD_REQUEST, Phase.HOLDING)
_AFTER_TAKEOFF = (Phase.TRACKING, Phase.HOLD_REQUEST, Phase.HOLDING, Phase.LANDING, Phase.DISARMING)


class FlightMonitor:
    def __init__(self):
        self._hold_ref = None  # (north, east, height) where the hold began [m]
        self._hold_t0 = None
        self._hold_t1 = None
        self.hold_alt_err_max_m = 0.0
        self.hold_pos_err_max_m = 0.0
        self.touchdown_m_s: float | None = None  # the fastest descent near the ground [m/s]
        self._down = False
        self._last = None

    def update(self, phase: Phase, tel, now: float) -> None:
        p = tel.position
        if p is None or p is self._last:
            return
        self._last = p
        h = tel.alt_m
        if not math.isfinite(h):
            return
        if phase in _HOLD and not tel.landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND:
            if self._hold_ref is None:
                if math.hypot(p.vx, p.vy) > HOLD_SETTLED_M_S:
                    return  # still braking from the trajectory's speed: not holding yet
                self._hold_ref, self._hold_t0 = (p.x, p.y, h), now
            n, e, h0 = self._hold_ref
            self.hold_alt_err_max_m = max(self.hold_alt_err_max_m, abs(h - h0))
            self.hold_pos_err_max_m = max(self.hold_pos_err_max_m, math.hypot(p.x - n, p.y - e))
            self._hold_t1 = now
        if phase in _AFTER_TAKEOFF and not self._down:
            if tel.landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND or not tel.armed:
                self._down = True
            elif h < TOUCHDOWN_BAND_M:
                self.touchdown_m_s = max(self.touchdown_m_s or 0.0, p.vz)

    def report(self) -> dict:
        held = self._hold_t0 is not None
        return {"hold": {"alt_err_max_m": self.hold_alt_err_max_m if held else None,
                         "pos_err_max_m": self.hold_pos_err_max_m if held else None,
                         "held_s": (self._hold_t1 - self._hold_t0) if held else 0.0},
                "touchdown_m_s": self.touchdown_m_s}
