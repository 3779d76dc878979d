"""Setpoint acceptance: SET_ATTITUDE_TARGET, SET_POSITION_TARGET_LOCAL_NED and
SET_ACTUATOR_CONTROL_TARGET checked and turned into inner-loop demands (PX4's offboard
input, ArduCopter's GUIDED input). An attitude's body rates are the personality's
(`attitude_rates`): PX4 keeps the yaw rate only, as a feed-forward about world z; ArduCopter
4.5+ (GCS_Mavlink.cpp handle_message_set_attitude_target) takes all three FRD body rates or
none, and they reach its attitude loop as a feed-forward (sim_bridge.inner, AttitudeDemand).

A setpoint is validated whole: a bad one is rejected (never clamped), counted and said in a
STATUSTEXT at most once a second, and it does not refresh the stream. Which modes take which
message is the personality's (`accepts_setpoint`); PX4 takes every one in every mode.
"""
from __future__ import annotations

import math
from collections import deque

from quadlink.base import frames

from .. import inner
from .common import NAN, SEV_INFO, SEV_WARNING, SetpointRejected, check_vec, mavlink
from ..personality import Event, Mode

REJECT_TEXT_INTERVAL_S = 1.0
ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET = 32  # newer common.xml; not in pymavlink 2.4.50's enum


class Setpoints:
    """The latest accepted demand (`demand`) and when it came (`last_t_s`).

    With [imperfections] rate_loop_delay_s an accepted demand waits that long (rounded to the
    1 ms physics step) before `release` hands it to the loops; the stream counts as refreshed
    on receipt, as the autopilot's input is (only the path to the loops is slow)."""

    def __init__(self, ap):
        self.ap = ap  # the Autopilot: personality, parameters, commander, navigator, outbox
        self.delay_s = round(ap.cfg.imperfections.rate_loop_delay_s * 1000.0) / 1000.0
        self.reset()

    def reset(self) -> None:
        self.last_t_s = -math.inf
        self.demand = None
        self._pending: deque = deque()  # (time it reaches the loops, demand)
        self._reject_text_t = -math.inf
        self._reject_suppressed = 0
        self._said_once: set[str] = set()

    def fresh(self, now: float) -> bool:
        """A setpoint recent enough to enter OFFBOARD (PX4: "a stream at > 2 Hz")."""
        fresh = now - self.last_t_s <= self.ap.cfg.failsafe.offboard_entry_fresh_s
        if self.delay_s > 0.0:  # and one has reached the loops (else OFFBOARD would idle)
            return fresh and self.demand is not None
        return fresh

    def release(self, now: float) -> None:
        """The delayed demands whose time has come reach the loops (the latest one wins)."""
        p = self._pending
        while p and p[0][0] <= now + 1e-9:
            self.demand = p.popleft()[1]

    def handle(self, now: float, msg) -> None:
        kind = msg.get_type()
        ap = self.ap
        try:
            self._check_mode(kind)
            if kind == "SET_ATTITUDE_TARGET":
                demand = self._parse_attitude_target(msg)
            elif kind == "SET_POSITION_TARGET_LOCAL_NED":
                demand = self._parse_position_target(msg)
            else:
                demand = self._parse_actuator_target(msg)
        except SetpointRejected as e:
            self._rejected(now, e)
            return
        ap.stats.setpoints_accepted += 1
        self.last_t_s = now
        if self.delay_s > 0.0:
            self._pending.append((now + self.delay_s, demand))
        else:
            self.demand = demand
        cmdr = ap.commander
        if cmdr.can(Event.SETPOINT_TAKES_OVER):  # ArduPilot: GUIDED's takeoff gives way to it
            cmdr.fire(Event.SETPOINT_TAKES_OVER)
        if cmdr.mode in (Mode.GUIDED, Mode.GUIDED_NOGPS):
            ap.navigator.guided_tracking = True
            ap.navigator.guided_timed_out = False

    def _rejected(self, now: float, e: SetpointRejected) -> None:
        stats, out = self.ap.stats, self.ap.out
        stats.setpoints_rejected += 1
        if e.once:
            if str(e) not in self._said_once:
                self._said_once.add(str(e))
                out.statustext(SEV_INFO, f"Setpoint rejected: {e} (said once)")
            return
        if now - self._reject_text_t >= REJECT_TEXT_INTERVAL_S:
            more = f" (+{self._reject_suppressed} more)" if self._reject_suppressed else ""
            out.statustext(SEV_WARNING, f"Setpoint rejected: {e}{more}; "
                           f"{stats.setpoints_rejected} so far")
            self._reject_text_t = now
            self._reject_suppressed = 0
        else:
            self._reject_suppressed += 1

    def _check_mode(self, kind: str) -> None:
        """ArduPilot takes GUIDED setpoints in its GUIDED modes only (PX4: in every mode)."""
        pers = self.ap.pers
        mode = self.ap.commander.mode
        gone = pers.setpoint_unsupported(kind, self.ap.version)
        if gone:  # as ArduPilot's missing input: said once, still a lockstep step
            raise SetpointRejected(gone, once=True)
        if pers.accepts_setpoint(kind, mode):
            return
        modes = sorted({pers.mode_name(m) for m in pers.setpoint_modes[kind]})
        if not modes:  # ArduPilot ignores it silently; in lockstep it still advances the clock
            raise SetpointRejected(f"{kind} is not an input of {pers.title}", once=True)
        raise SetpointRejected(f"{kind} ignored in {pers.mode_name(mode)}: {pers.title} accepts it in "
                               f"{' and '.join(modes)} only")

    def _parse_attitude_target(self, m):
        mask = m.type_mask
        if mask & ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET:
            raise SetpointRejected("SET_ATTITUDE_TARGET thrust_body unsupported (use thrust)")
        if mask & mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE:
            raise SetpointRejected("SET_ATTITUDE_TARGET without thrust unsupported")
        t = m.thrust
        if not (math.isfinite(t) and 0.0 <= t <= 1.0):
            raise SetpointRejected(f"thrust {t} outside [0, 1]")
        rate_bits = mask & 7
        params = self.ap.params
        pers = self.ap.pers
        lim = params["QL_SP_RATE_MAX"]
        if mask & mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
            if rate_bits:
                raise SetpointRejected(f"type_mask {mask}: rates-only setpoint must give all three rates")
            r = (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate)
            check_vec("body rate", r, lim, "rad/s")
            thrust, climb = pers.thrust_meaning(t, params)
            return inner.RateDemand(frames.frd_to_flu(r), thrust, climb, self._boost(thrust))
        q = tuple(m.q)
        if not all(math.isfinite(c) for c in q):
            raise SetpointRejected("non-finite attitude quaternion")
        n = math.sqrt(sum(c * c for c in q))
        if abs(n - 1.0) > self.ap.cfg.limits.quat_norm_tol:
            raise SetpointRejected(f"attitude quaternion norm {n:.3f} is not 1")
        q = tuple(c / n for c in q)
        yaw_ff, rate_ff = 0.0, inner.ZERO3
        if pers.attitude_rates == "body":
            # ArduCopter: the three body rates go with the attitude as its feed-forward, or none
            if rate_bits == 0:
                r = (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate)
                check_vec("body rate", r, lim, "rad/s")
                rate_ff = frames.frd_to_flu(r)
            elif rate_bits != 7:
                raise SetpointRejected(f"type_mask {mask}: {pers.title} takes an attitude's body rates "
                                       f"all three or none")
        elif not rate_bits & mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE:
            check_vec("yaw rate", (m.body_yaw_rate,), lim, "rad/s")
            yaw_ff = frames.ned_to_nwu((0.0, 0.0, m.body_yaw_rate))[2]
        thrust, climb = pers.thrust_meaning(t, params)
        return inner.AttitudeDemand(frames.quat_ned_to_nwu(q), thrust, yaw_ff, climb, self._boost(thrust),
                                    rate_ff)

    def _boost(self, thrust: float) -> bool:
        return math.isfinite(thrust) and self.ap.pers.thrust_angle_boost(self.ap.params)

    def _parse_position_target(self, m):
        if m.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
            raise SetpointRejected(f"SET_POSITION_TARGET_LOCAL_NED frame {m.coordinate_frame} unsupported "
                                   f"(use MAV_FRAME_LOCAL_NED = 1)")
        mask = m.type_mask
        if mask & mavlink.POSITION_TARGET_TYPEMASK_FORCE_SET:
            raise SetpointRejected("force setpoints unsupported")
        lim = self.ap.cfg.limits
        groups = []
        for bit0, vals, name, mx in ((1, (m.x, m.y, m.z), "position", lim.pos_max_m),
                                     (8, (m.vx, m.vy, m.vz), "velocity", lim.vel_max_m_s),
                                     (64, (m.afx, m.afy, m.afz), "acceleration", lim.acc_max_m_s2)):
            g = []
            for k in range(3):
                if mask & (bit0 << k):
                    g.append(NAN)
                else:
                    v = vals[k]
                    if not (math.isfinite(v) and abs(v) <= mx):
                        raise SetpointRejected(f"{name}[{'xyz'[k]}] = {v} (limit {mx:g})")
                    g.append(v)
            groups.append(tuple(g))
        for k in range(3):
            if all(math.isnan(g[k]) for g in groups):
                raise SetpointRejected(f"type_mask {mask}: axis {'xyz'[k]} has no position, velocity or acceleration")
        yaw = yaw_rate = NAN
        if not mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE:
            if not (math.isfinite(m.yaw) and abs(m.yaw) <= 2.0 * math.pi):
                raise SetpointRejected(f"yaw {m.yaw} outside [-2 pi, 2 pi]")
            yaw = frames.euler_ned_to_nwu((0.0, 0.0, m.yaw))[2]
        if not mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE:
            check_vec("yaw rate", (m.yaw_rate,), self.ap.params["QL_SP_RATE_MAX"], "rad/s")
            yaw_rate = frames.ned_to_nwu((0.0, 0.0, m.yaw_rate))[2]
        if not math.isnan(groups[0][2]):  # z is from the estimator's origin, not the ground
            groups[0] = (groups[0][0], groups[0][1], self.ap.estimator.to_true_ned_z(groups[0][2]))
        pos, vel, acc = (frames.ned_to_nwu(g) for g in groups)
        return inner.PositionDemand(pos, vel, acc, yaw, yaw_rate)

    def _parse_actuator_target(self, m):
        if m.group_mlx != 0:
            raise SetpointRejected(f"actuator control group {m.group_mlx} unsupported (use group 0)")
        c = tuple(m.controls)
        check_vec("actuator controls[0..2]", c[:3], 1.0, "")
        if not (math.isfinite(c[3]) and 0.0 <= c[3] <= 1.0):
            raise SetpointRejected(f"actuator controls[3] (thrust) {c[3]} outside [0, 1]")
        return inner.TorqueDemand(frames.frd_to_flu(c[:3]), c[3])
