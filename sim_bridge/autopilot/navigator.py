"""The navigator: what the vehicle flies in each mode that is not a pilot's or a companion's
setpoint (PX4's navigator and flight tasks, ArduCopter's mode run functions).

Hold / LOITER / GUIDED hold the point where the vehicle brakes to rest, AUTO.TAKEOFF climbs
to the takeoff altitude, LAND descends at the land speed, RTL climbs, returns on a straight
line and lands, DO_REPOSITION flies a straight line. AUTO-mode lines are smoothed by a
trapezoidal speed profile (`Ramp`); offboard setpoints are not, as in PX4. ArduCopter's
GUIDED / GUIDED_NOGPS setpoint timeouts (GUID_TIMEOUT) live here too.

`demand(now, state)` returns the inner loops' demand (inner.*Demand).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from quadlink.base import frames

from .. import inner
from .common import ACCEPTED, DENIED, NAN, SEV_INFO, SEV_WARNING, TEMP_REJECTED, UNSUPPORTED_FRAME, mavlink
from .geodesy import global_to_local
from ..personality import Event, Mode


class Navigator:
    def __init__(self, ap):
        self.ap = ap  # the Autopilot: state, parameters, commander, setpoints, outbox
        self.reset()

    def reset(self) -> None:
        self.target = None           # (north, west, up) hold / takeoff / land point, NWU
        self.ramp = None             # a straight-line goto in progress (Ramp)
        self.target_yaw = NAN
        self.rtl_phase = "climb"
        self.hold_on_ground = True
        self.takeoff_alt_up = NAN    # NWU z of the takeoff target
        self.guided_tracking = False  # ArduPilot GUIDED: a setpoint took over from the hold
        self.guided_timed_out = False
        self.level_yaw = NAN

    def enter_mode(self, mode: Mode, now: float, takeoff_alt_up: float = NAN) -> None:
        """Capture the mode's targets from the vehicle as it is now."""
        ap = self.ap
        x = ap.state.x
        landed = ap.state.landed
        self.target_yaw = x[8]
        self.ramp = None
        if mode in (Mode.HOLD, Mode.GUIDED, Mode.BRAKE):
            self.hold_on_ground = landed
            self.target = braking_point(x, ap.gains)
            self.guided_tracking = False
        elif mode is Mode.ALT_HOLD:
            self.hold_on_ground = landed
            self.level_yaw = x[8]
        elif mode is Mode.GUIDED_NOGPS:
            # ArduCopter angle_control_start: level, zero climb rate, until a setpoint comes
            self.guided_tracking = True
            ap.setpoints.demand = None
            self.guided_timed_out = False
            self.level_yaw = x[8]
        elif mode is Mode.TAKEOFF:
            # NWU z is height above home
            alt = takeoff_alt_up if math.isfinite(takeoff_alt_up) else ap.q("default_takeoff_alt_m")
            self.takeoff_alt_up = alt
            self.target = (x[0], x[1], alt)
        elif mode in (Mode.LAND, Mode.RTL_LAND):
            bp = braking_point(x, ap.gains)
            self.target = (bp[0], bp[1], NAN)
        elif mode is Mode.RTL:
            self.rtl_phase = "climb"
            self.goto(now, (x[0], x[1], x[2]), (x[0], x[1], max(x[2], ap.q("rtl_alt_m"))))

    def demand(self, now: float, s):
        ap = self.ap
        cmdr = ap.commander
        x = s.x
        m = cmdr.mode
        if m is Mode.OFFBOARD:
            return ap.setpoints.demand
        if m is Mode.STABILIZE:
            return inner.IdleDemand()  # no RC: throttle at zero (flight into STABILIZE is refused)
        if m in (Mode.GUIDED, Mode.GUIDED_NOGPS) and self.guided_tracking:
            return self._guided_demand(now, s)
        if m in (Mode.HOLD, Mode.GUIDED, Mode.BRAKE):
            climb = ap.pilot_climb_m_s() if m is Mode.HOLD else 0.0
            if climb != 0.0:
                return self._pilot_hold_demand(s, climb)
            if self.hold_on_ground and s.landed:
                return inner.IdleDemand()
            self.hold_on_ground = False
            return self._hold_demand(now)
        if m is Mode.ALT_HOLD:
            # ArduCopter ALT_HOLD with the sticks centred: level, the throttle's climb rate
            climb = ap.pilot_climb_m_s()
            if s.landed and not climb > 0.0:
                return inner.IdleDemand()
            return inner.AttitudeDemand(frames.euler_to_quat((0.0, 0.0, self.level_yaw)), NAN, 0.0, climb)
        if m is Mode.TAKEOFF:
            if abs(x[2] - self.takeoff_alt_up) <= ap.cfg.flight.takeoff_accept_m and not s.landed:
                cmdr.fire(Event.TAKEOFF_DONE)
                self.hold_on_ground = False
                self.target = (self.target[0], self.target[1], self.takeoff_alt_up)
                then = "Hold" if cmdr.mode is Mode.HOLD else f"holding in {cmdr.mode_name}"
                ap.out.statustext(SEV_INFO, f"Takeoff done at {x[2]:.1f} m: {then}")
                return inner.PositionDemand(pos_nwu_m=self.target, yaw_rad=self.target_yaw)
            return inner.PositionDemand(pos_nwu_m=self.target, yaw_rad=self.target_yaw,
                                        vel_up_max_m_s=ap.q("takeoff_speed_m_s"))
        if m in (Mode.LAND, Mode.RTL_LAND):
            if s.landed:
                return inner.IdleDemand()
            v = ap.pers.land_speed_m_s(x[2], ap.params)
            return inner.PositionDemand(pos_nwu_m=self.target, vel_nwu_m_s=(NAN, NAN, -v),
                                        yaw_rad=self.target_yaw, vel_dn_max_m_s=v)
        # RTL: climb, return at altitude, then land
        alt = self.target[2]
        if self.rtl_phase == "climb" and x[2] >= alt - 0.3:
            self.rtl_phase = "return"
            self.goto(now, (x[0], x[1], x[2]), (0.0, 0.0, alt))
            ap.out.statustext(SEV_INFO, "RTL: returning home")
        if (self.rtl_phase == "return" and self.ramp is None and math.hypot(x[0], x[1]) < 0.3
                and math.hypot(x[3], x[4]) < 0.3):
            cmdr.fire(Event.RTL_HOME)  # PX4: AUTO.LAND; ArduPilot: RTL's own final descent
            self.enter_mode(cmdr.mode, now)
            self.target = (0.0, 0.0, NAN)  # land on home, not where the braking would end
            ap.out.statustext(SEV_INFO, "RTL: home reached, landing")
            return self.demand(now, s)
        return self._hold_demand(now)

    def _guided_demand(self, now: float, s):
        """ArduCopter GUIDED / GUIDED_NOGPS tracking a setpoint. Attitude and rate setpoints
        time out after GUID_TIMEOUT to level with zero climb rate (mode_guided.cpp
        angle_control_run); velocity and acceleration targets time out to a stop; position
        targets persist. On the ground only a climb (or thrust) above zero spools up."""
        ap = self.ap
        sp = ap.setpoints
        d = sp.demand
        timeout = ap.q("setpoint_timeout_s")
        stale = d is not None and now - sp.last_t_s > timeout
        if stale and isinstance(d, inner.PositionDemand):
            if all(math.isnan(v) for v in d.vel_nwu_m_s + d.acc_nwu_m_s2):
                return d
            self.guided_tracking = False
            self.enter_mode(Mode.GUIDED, now)
            ap.out.statustext(SEV_WARNING, f"GUIDED: no setpoint for {timeout:g} s "
                              f"(GUID_TIMEOUT): stopping")
            return self.demand(now, s)
        if d is None or stale:
            if stale and not self.guided_timed_out:
                self.guided_timed_out = True
                self.level_yaw = s.x[8]
                ap.out.statustext(SEV_WARNING, f"GUIDED: no setpoint for {timeout:g} s "
                                  f"(GUID_TIMEOUT): levelling, holding altitude")
            d = inner.AttitudeDemand(frames.euler_to_quat((0.0, 0.0, self.level_yaw)), NAN, 0.0, 0.0)
        if s.landed and isinstance(d, (inner.RateDemand, inner.AttitudeDemand)):
            up = d.climb_up_m_s if math.isfinite(d.climb_up_m_s) else d.thrust_norm
            if not up > 0.0:
                return inner.IdleDemand()
        return d

    def goto(self, now: float, start, target) -> None:
        """Fly a straight line to `target` (NWU) on a trapezoidal speed profile, as PX4's AUTO
        modes smooth their setpoints (offboard setpoints are not smoothed, as in PX4); the
        speeds are the personality's (MPC_XY_VEL_MAX ... / WPNAV_SPEED ...)."""
        q = self.ap.q
        self.target = target
        self.ramp = Ramp.between(start, target, now, q("goto_xy_m_s"), q("goto_up_m_s"),
                                 q("goto_dn_m_s"), q("goto_acc_m_s2"))

    def _pilot_hold_demand(self, s, climb: float):
        """ArduCopter LOITER: the horizontal hold, and the climb rate of the pilot's throttle
        (no RC: minimum throttle, a descent at PILOT_SPEED_DN down to the ground)."""
        if s.landed and not climb > 0.0:
            self.hold_on_ground = True
            return inner.IdleDemand()
        self.hold_on_ground = False
        self.ramp = None
        t = self.target
        speed = abs(climb)
        return inner.PositionDemand(pos_nwu_m=(t[0], t[1], NAN), vel_nwu_m_s=(NAN, NAN, climb),
                                    yaw_rad=self.target_yaw, vel_up_max_m_s=speed, vel_dn_max_m_s=speed)

    def _hold_demand(self, now: float):
        if self.ramp is not None:
            pos, vel, acc = self.ramp.at(now)
            if self.ramp.done(now):
                self.ramp = None
            return inner.PositionDemand(pos_nwu_m=pos, vel_nwu_m_s=vel, acc_nwu_m_s2=acc,
                                        yaw_rad=self.target_yaw)
        return inner.PositionDemand(pos_nwu_m=self.target, yaw_rad=self.target_yaw)

    def cmd_reposition(self, msg, link, now, p, frame):
        """MAV_CMD_DO_REPOSITION: hold at a new point (QGC "go to", MAVSDK goto_location); PX4
        flies there in Hold, ArduCopter in GUIDED."""
        ap = self.ap
        cmdr = ap.commander
        cmd = mavlink.MAV_CMD_DO_REPOSITION
        if not cmdr.armed or ap.state.landed:
            ap.out.ack(msg, link, cmd, TEMP_REJECTED, "Reposition denied: not flying")
            return
        allowed = ap.pers.reposition_int_frames
        if frame is not None and allowed is not None and frame not in allowed:
            ap.out.ack(msg, link, cmd, UNSUPPORTED_FRAME,
                       f"Reposition denied: frame {frame} unsupported")
            return
        lat, lon, alt = p[4], p[5], p[6]
        if frame is not None:  # COMMAND_INT: degE7 in x, y
            unset = (0, 0x7FFFFFFF)
            lat = NAN if lat in unset else lat * 1e-7
            lon = NAN if lon in unset else lon * 1e-7
        x = ap.state.x
        home = ap.cfg.home
        n, w, up = x[0], x[1], x[2]
        if math.isfinite(lat) and math.isfinite(lon):
            if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                ap.out.ack(msg, link, cmd, DENIED, "Reposition denied: latitude/longitude out of range")
                return
            n, e = global_to_local(lat, lon, home.lat_deg, home.lon_deg)
            w = -e
        if math.isfinite(alt):
            if frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
                up = alt
            else:
                up = alt - home.alt_m
        if math.hypot(n - x[0], w - x[1]) > ap.cfg.limits.pos_max_m or up < 0.5:
            ap.out.ack(msg, link, cmd, DENIED, "Reposition denied: target too far or below 0.5 m")
            return
        where = ap.pers.reposition_mode  # PX4: Hold; ArduPilot: GUIDED
        if cmdr.mode is not where:
            cmdr.request_mode(where, now)
        if cmdr.can(Event.SETPOINT_TAKES_OVER):  # ArduPilot: a new GUIDED target ends its takeoff
            cmdr.fire(Event.SETPOINT_TAKES_OVER)
        self.guided_tracking = False
        cmdr.clear_failsafe()
        self.hold_on_ground = False
        self.goto(now, (x[0], x[1], x[2]), (n, w, up))
        if math.isfinite(p[3]):
            self.target_yaw = frames.euler_ned_to_nwu((0.0, 0.0, math.radians(p[3])))[2]
        ap.out.ack(msg, link, cmd, ACCEPTED)


@dataclass(frozen=True, slots=True)
class Ramp:
    """Position, velocity and acceleration along a straight line from p0 to p1,
    trapezoidal in speed: accelerate at `acc`, cruise at `speed`, decelerate; from t0 [s]."""

    p0: tuple
    p1: tuple
    t0: float
    speed: float
    acc: float
    t_acc: float
    t_cruise: float
    length: float

    @staticmethod
    def between(p0, p1, t0, xy_max, up_max, dn_max, acc) -> "Ramp":
        d = math.dist(p0, p1)
        if d < 1e-6:
            return Ramp(p0, p1, t0, 1.0, acc, 0.0, 0.0, 0.0)
        u = [(b - a) / d for a, b in zip(p0, p1)]
        limits = []
        if math.hypot(u[0], u[1]) > 1e-6:
            limits.append(xy_max / math.hypot(u[0], u[1]))
        if abs(u[2]) > 1e-6:
            limits.append((up_max if u[2] > 0.0 else dn_max) / abs(u[2]))
        v = min(limits)
        t_acc = v / acc
        if acc * t_acc * t_acc > d:  # never reaches cruise: a triangle
            t_acc = math.sqrt(d / acc)
            v = acc * t_acc
        t_cruise = (d - acc * t_acc * t_acc) / v
        return Ramp(tuple(p0), tuple(p1), t0, v, acc, t_acc, t_cruise, d)

    def done(self, t: float) -> bool:
        return t - self.t0 >= 2.0 * self.t_acc + self.t_cruise

    def at(self, t: float):
        if self.length == 0.0 or self.done(t):
            return self.p1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        tau = max(0.0, t - self.t0)
        a, v, ta, tc = self.acc, self.speed, self.t_acc, self.t_cruise
        if tau < ta:
            s, sd, sdd = 0.5 * a * tau * tau, a * tau, a
        elif tau < ta + tc:
            s, sd, sdd = 0.5 * a * ta * ta + v * (tau - ta), v, 0.0
        else:
            r = 2.0 * ta + tc - tau
            s, sd, sdd = self.length - 0.5 * a * r * r, a * r, -a
        d = [b - a0 for a0, b in zip(self.p0, self.p1)]
        L = self.length
        return (tuple(a0 + di * s / L for a0, di in zip(self.p0, d)),
                tuple(di * sd / L for di in d), tuple(di * sdd / L for di in d))


def braking_point(x, g: inner.InnerGains):
    """Where the position loop, started now, brings the vehicle to rest: target = p + v / P
    makes the initial velocity setpoint equal the current velocity (no jerk back)."""
    def axis(p, v, kp, cap):
        d = v / kp if kp > 0.0 else 0.0
        return p + max(-cap, min(cap, d))
    return (axis(x[0], x[3], g.mpc_xy_p, 10.0), axis(x[1], x[4], g.mpc_xy_p, 10.0),
            max(0.0, axis(x[2], x[5], g.mpc_z_p, 5.0)))
