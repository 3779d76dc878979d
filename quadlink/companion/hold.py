"""The hold after the trajectory, where the autopilot's own hold aims elsewhere: PX4's Hold
aims at a braking point it predicts from the speed on entry and creeps on to it, so once the
vehicle has braked its target is moved to where the vehicle is (MAV_CMD_DO_REPOSITION;
PX4Profile.hold_reposition). Sans-I/O, part of quadlink.companion.mission."""
from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink2

from quadlink.companion.actions import Notice


class HoldWhereBraked:
    def __init__(self, mission):
        self.ms = mission
        self.stage = None  # None, "sent", "done": Hold's target moved to the rest point
        self.min_speed = None  # (the lowest sideways speed in the hold, when) [m/s, s]

    def tick(self, now: float) -> None:
        """Once the vehicle has braked, move the autopilot's hold target to where it is; a
        refusal leaves the autopilot's own hold."""
        ms = self.ms
        t, cfg, cmd = ms.tel, ms.cfg, mavlink2.MAV_CMD_DO_REPOSITION
        if self.stage is None:
            p = t.position
            if p is None:
                return
            # Braked: slow enough, or no longer slowing (PX4 then flies on to its predicted
            # point at 0.4-0.7 m/s in SITL, never as slow as hold_settled_m_s).
            speed = math.hypot(p.vx, p.vy)
            if self.min_speed is None or speed < self.min_speed[0] - 0.01:
                self.min_speed = (speed, now)
            since = self.min_speed[1]
            if speed > cfg.hold_settled_m_s and (now - since < cfg.hold_braked_s
                                                 or speed > cfg.hold_braked_max_m_s):
                return  # (moved while fast, PX4 passes the point and flies back: 0.59 m in SITL)
            fresh = now - t.global_position_t <= cfg.telemetry_fresh_s
            self.stage = "sent"
            ms.cmds.request(now, cmd, ms.profile.hold_here(ms.vehicle, t.global_position if fresh else None))
            ms._emit(Notice(f"hold: braked at ({p.x:.2f}, {p.y:.2f}) m NED, holding there "
                            f"(DO_REPOSITION{'' if fresh else ' to the current position: no GLOBAL_POSITION_INT'})"))
        elif self.stage == "sent":
            ok, why = ms.cmds.result(cmd)
            if ok is not None:
                self.stage = "done"
            if ok is False:
                ms._emit(Notice(f"hold: moving the hold target to where the vehicle braked failed "
                                f"({why}): the autopilot's own hold goes on", "warn"))

    def put_back_in_hold(self, now: float, land_ok_t: float) -> bool:
        """During the landing: has a DO_REPOSITION of ours, delivered after NAV_LAND (a link that
        reorders), put the vehicle back in hold? PX4 flies DO_REPOSITION in Hold whatever it was
        doing. Judged on a heartbeat at least 1.5 s younger than the accepted NAV_LAND (one sent
        before the landing began may arrive after its acknowledgement), airborne."""
        t = self.ms.tel
        return (self.stage is not None and t.heartbeat is not None
                and t.heartbeat_t >= land_ok_t + 1.5 and self.ms.profile.is_hold(t.heartbeat)
                and (t.landed_state == mavlink2.MAV_LANDED_STATE_IN_AIR or t.alt_m > 0.2))
