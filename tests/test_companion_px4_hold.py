"""PX4's Hold after the trajectory, as a sans-I/O fake on a fake clock: PX4 1.15 aims Hold at a
braking point it predicts from the speed on entry (navigator calculate_breaking_stop), the
vehicle brakes short of it and creeps on. The mission must, once braked, move Hold's target to
where the vehicle is (MAV_CMD_DO_REPOSITION as COMMAND_INT, param2 = 1 or PX4 refuses it), so
that the hold stays within 0.5 m of where it began, judged as tests/flight_tlog.py does."""
from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from quadlink.companion.mission import Outcome, Phase, StopTrajectory
from test_companion_mission import PX4_LOITER, PX4_OFFBOARD, Pair, mission
from test_companion_real_autopilots import ColdPX4

LAT0_E7, LON0_E7, ALT0_M = 473977420, 85455940, 488.0
E7_PER_M = 1e7 / 111_320.0  # degE7 of latitude per metre north (longitude: not moved here)
UNSET = 0x7FFFFFFF


class CreepingPX4(ColdPX4):
    """ColdPX4 moving north at `speed_m_s` in offboard. Hold entered at speed v aims at
    v * `predict_s` further on; the vehicle brakes at `brake_m_s2` down to `creep_m_s`, then
    creeps to that point. DO_REPOSITION (COMMAND_INT) with a latitude holds there, without one
    where the vehicle is; without param2 bit 0 it is refused, as PX4's commander does (and with
`refuse_reposition` always). With
    `global_position=False` no GLOBAL_POSITION_INT (as a lockstep link switches it off)."""

    def __init__(self, *, speed_m_s=1.5, predict_s=0.7, brake_m_s2=3.0, creep_m_s=0.15,
                 global_position=True, refuse_reposition=False, **kw):
        super().__init__(**kw)
        self.speed, self.predict_s, self.brake, self.creep = speed_m_s, predict_s, brake_m_s2, creep_m_s
        self.global_position, self.refuse_reposition = global_position, refuse_reposition
        self.x = self.vx = 0.0
        self.hold_x = None
        self.track = []  # (now, x, vx) as sent
        self.repositions = []  # the COMMAND_INT messages received
        self.prev_t = None

    def handle(self, msg, now):
        if msg.get_type() == "COMMAND_INT" and msg.command == mavlink2.MAV_CMD_DO_REPOSITION:
            self.repositions.append(msg)
            if int(msg.param2) & 1 == 0:
                return [self._ack(msg.command, mavlink2.MAV_RESULT_UNSUPPORTED)]
            if self.refuse_reposition:
                return [self._ack(msg.command, mavlink2.MAV_RESULT_DENIED)]
            self.mode = PX4_LOITER
            self.hold_x = self.x if msg.x == UNSET else (msg.x - LAT0_E7) / E7_PER_M
            return [self._ack(msg.command, 0)]
        was = self.mode
        out = super().handle(msg, now)
        if was == PX4_OFFBOARD and self.mode == PX4_LOITER:
            self.hold_x = self.x + self.vx * self.predict_s  # the predicted braking point
        return out

    def _move(self, now):
        dt = 0.0 if self.prev_t is None else now - self.prev_t
        self.prev_t = now
        if self.mode == PX4_OFFBOARD:
            self.vx = self.speed
        elif self.hold_x is not None:
            gap = self.hold_x - self.x
            if abs(gap) < 1e-3:
                self.vx = 0.0
            elif abs(self.vx) > self.creep:
                self.vx = math.copysign(max(self.creep, abs(self.vx) - self.brake * dt), self.vx)
            else:
                self.vx = math.copysign(min(self.creep, abs(gap) / max(dt, 1e-9)), gap)
        self.x += self.vx * dt

    def tick(self, now):
        self._move(now)
        out = []
        for m in super().tick(now):
            if m.get_type() == "LOCAL_POSITION_NED":
                m.x, m.vx = self.x, self.vx
                self.track.append((now, self.x, self.vx))
                if self.global_position:
                    out.append(mavlink2.MAVLink_global_position_int_message(
                        m.time_boot_ms, LAT0_E7 + round(self.x * E7_PER_M), LON0_E7,
                        round(1e3 * (ALT0_M - m.z)), round(-1e3 * m.z), 0, 0, 0, 0))
            out.append(m)
        return out


def hold_departure(p: Pair, settled_m_s=0.2):
    """As tests/flight_tlog.py: from the first sample after the trajectory's end moving at no
    more than `settled_m_s` until NAV_LAND, the largest horizontal departure from it."""
    t_end = next(t for t, a in p.actions if isinstance(a, StopTrajectory))
    t_land = next(t for t, c in p.v.commands if c == mavlink2.MAV_CMD_NAV_LAND)
    held = [(x, vx) for t, x, vx in p.v.track if t_end <= t < t_land]
    i = next(i for i, (_, vx) in enumerate(held) if abs(vx) <= settled_m_s)
    return max(abs(x - held[i][0]) for x, _ in held[i:]), held[i][0]


def test_px4_hold_is_moved_to_where_the_vehicle_braked_and_stays_within_half_a_metre():
    v = CreepingPX4()
    p = Pair(mission(hold_s=5.0), v)
    fin = p.run()
    assert fin is not None and fin.outcome is Outcome.COMPLETED, p.notices()[-5:]
    departure, x0 = hold_departure(p)
    assert departure <= 0.5, (departure, p.notices()[-8:])
    # one reposition, in Hold, to the latitude where it had braked, asking for the mode change
    assert len(v.repositions) == 1
    r = v.repositions[0]
    assert r.frame == mavlink2.MAV_FRAME_GLOBAL_INT and r.param2 == mavlink2.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
    assert (r.x - LAT0_E7) / E7_PER_M == pytest.approx(x0, abs=0.05) and r.y == LON0_E7
    assert r.z == pytest.approx(ALT0_M + 2.0, abs=0.1)  # AMSL, the hold's height
    sent_t = next(t for t, kind in p.sent if kind == "COMMAND_INT")
    holding = [(t, nxt) for t, ph, ev, nxt in p.m.history if nxt in (Phase.HOLDING, Phase.LANDING)]
    assert holding[0][1] is Phase.HOLDING and holding[0][0] < sent_t < holding[1][0]
    assert any("hold: braked at" in n for n in p.notices())


def test_without_global_position_the_hold_is_moved_to_where_the_vehicle_is():
    v = CreepingPX4(global_position=False)
    p = Pair(mission(hold_s=5.0), v)
    fin = p.run()
    assert fin.outcome is Outcome.COMPLETED, p.notices()[-5:]
    assert hold_departure(p)[0] <= 0.5
    (r,) = v.repositions
    assert (r.x, r.y) == (UNSET, UNSET) and math.isnan(r.z)
    assert any("no GLOBAL_POSITION_INT" in n for n in p.notices())


def test_a_refused_reposition_leaves_the_autopilots_hold_and_lands():
    v = CreepingPX4(refuse_reposition=True)  # e.g. PX4's geofence: "Reposition denied"
    p = Pair(mission(hold_s=5.0), v)
    fin = p.run()
    assert fin.outcome is Outcome.COMPLETED, p.notices()[-5:]
    assert len(v.repositions) == 1 and v.mode != PX4_OFFBOARD
    assert any("the autopilot's own hold goes on" in n and "DENIED" in n for n in p.notices())


def test_px4_flying_on_to_its_braking_point_faster_than_settled_is_caught_when_braking_ends():
    # PX4 1.15.4 SITL: braked to 0.37 m/s, then on at 0.4-0.7 m/s to its predicted point; the
    # fake flies on at 0.4
    v = CreepingPX4(creep_m_s=0.4, predict_s=1.2)
    p = Pair(mission(hold_s=5.0), v)
    fin = p.run()
    assert fin.outcome is Outcome.COMPLETED, p.notices()[-5:]
    (r,) = v.repositions
    t_sent = next(t for t, kind in p.sent if kind == "COMMAND_INT")
    x_sent = next(x for t, x, _ in v.track if t >= t_sent)
    t_hold = next(t for t, ph, ev, nxt in p.m.history if nxt is Phase.HOLDING)
    x_braked = next(x for t, x, vx in v.track if t > t_hold and abs(vx) <= 0.4 + 1e-9)
    assert (r.x - LAT0_E7) / E7_PER_M == pytest.approx(x_sent, abs=0.05)
    assert x_sent - x_braked < 0.25  # within 0.3 s of the end of braking, not at the far point
    assert abs(v.x - x_sent) < 0.05  # and held there


def test_no_reposition_while_still_fast():
    v = CreepingPX4(creep_m_s=0.8, predict_s=2.0)  # flying on faster than hold_braked_max_m_s
    p = Pair(mission(hold_s=2.0), v)
    assert p.run().outcome is Outcome.COMPLETED
    assert v.repositions == []


class LateRepositionPX4(CreepingPX4):
    """CreepingPX4 whose link delivers the hold's DO_REPOSITION late, behind NAV_LAND (as a
    jittery radio reorders them): the vehicle lands, then the late reposition puts it back in
    Hold (PX4 flies DO_REPOSITION in Loiter, whatever it was doing) at its current height."""

    def __init__(self, **kw):
        super().__init__(**kw)
        self.late = None  # the reposition held back by the "link"
        self.redelivered = False

    def handle(self, msg, now):
        if (msg.get_type() == "COMMAND_INT" and msg.command == mavlink2.MAV_CMD_DO_REPOSITION
                and self.late is None):
            self.late = msg  # acknowledged by nobody yet: it arrives after the landing began
            return []
        out = super().handle(msg, now)
        if (msg.get_type() == "COMMAND_LONG" and msg.command == mavlink2.MAV_CMD_NAV_LAND
                and self.late is not None and not self.redelivered):
            self.redelivered = True
            self.land_t = now
        return out

    def tick(self, now):
        out = super().tick(now)
        if self.redelivered and self.late and now >= self.land_t + 0.3:
            late, self.late = self.late, False
            out += super().handle(late, now)
        return out


def test_a_late_reposition_that_puts_px4_back_in_hold_during_the_landing_is_landed_again():
    v = LateRepositionPX4()
    p = Pair(mission(hold_s=5.0), v)
    fin = p.run()
    assert v.redelivered and v.late is False  # the reposition did arrive late, in the landing
    assert fin.outcome is Outcome.COMPLETED, p.notices()[-5:]
    lands = [t for t, c in v.commands if c == mavlink2.MAV_CMD_NAV_LAND]
    assert len(lands) >= 2 and lands[-1] - v.land_t < 5.0  # landed again within seconds
    assert any("back in hold during the landing" in n for n in p.notices())
