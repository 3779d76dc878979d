"""The companion's mission as a sans-I/O state machine (the h11 / aioquic pattern).

`Mission` is fed decoded MAVLink messages and the current time, and returns actions
(quadlink.companion.actions): messages to send, notices for the operator, and "start / stop
flying the trajectory". It owns no socket, no clock and no controller, so every timeout is
tested with a fake clock and the whole protocol can be paired in memory with a fake autopilot.

Phases and the events that move between them live in one table (quadlink.companion.phases);
anything else raises `IllegalTransition`. Whatever happens (Ctrl-C, refusal, timeout,
controller fault) an airborne vehicle is handed to hold and landed.

The protocol contracts it follows (PX4; MAVSDK documents the same): setpoints must already be
streaming before offboard is requested (PRIMING), and the trajectory is anchored at the
vehicle's position and heading at the instant offboard is confirmed. Everything
autopilot-specific sits in an autopilot profile (quadlink.companion.profiles); the command
protocol in quadlink.companion.commands.
"""
from __future__ import annotations


from pymavlink.dialects.v20 import common as mavlink2

from quadlink.companion.actions import (Finished, Notice, Send, SetpointMode, StartTrajectory,
                                        StopTrajectory)
from quadlink.companion.commands import Commands
from quadlink.companion.hold import HoldWhereBraked
from quadlink.companion.messages import (Target, command_long, command_name, message_interval,
                                         param_request, param_set, position_target, result_name)
from quadlink.companion.missionconfig import OPTIONAL_PARAMS, TELEMETRY_MAX_HZ, MissionConfig, ParamValue
from quadlink.companion.outcome import EXIT_CODES, EXIT_CONNECT_FAILED, EXIT_INTERNAL_ERROR, EXIT_USAGE, Outcome
from quadlink.companion.params import Parameters
from quadlink.companion.preflight import PreflightWatch, preflight_problems, readiness
from quadlink.companion.phases import AIRBORNE_ABORT, P, TRANSITIONS, IllegalTransition, Phase
from quadlink.companion.profiles import (ARDUPILOT, PX4, ArduPilotProfile, ParamFix, PX4Profile,
                                         UnsupportedAutopilot, profile_for)
from quadlink.companion.telemetry import Telemetry

# Importers of quadlink.companion.mission find the mission's vocabulary here too.
__all__ = ["ARDUPILOT", "AIRBORNE_ABORT", "EXIT_CODES", "EXIT_CONNECT_FAILED", "EXIT_INTERNAL_ERROR",
           "EXIT_USAGE", "OPTIONAL_PARAMS", "PX4", "TELEMETRY_MAX_HZ", "TRANSITIONS", "ArduPilotProfile",
           "Finished", "IllegalTransition", "Mission", "MissionConfig", "Notice", "Outcome", "ParamFix",
           "ParamValue", "Phase", "PX4Profile", "Send", "SetpointMode", "StartTrajectory", "StopTrajectory",
           "Target", "Telemetry", "UnsupportedAutopilot", "command_long", "command_name", "message_interval",
           "param_request", "param_set", "profile_for", "result_name"]

_TELEMETRY_ONLY = frozenset({"ATTITUDE", "LOCAL_POSITION_NED"})


class Mission:
    def __init__(self, profile, config: MissionConfig, vehicle: Target = Target()):
        self.profile = profile
        self.cfg = config
        self.vehicle = vehicle
        self.tel = Telemetry(vehicle)
        self.phase = Phase.PREFLIGHT
        self.phase_t = None
        self.outcome: Outcome | None = None
        self.reason = ""
        self.abort_outcome: Outcome | None = None  # the first reason to abort is the one reported
        self.abort_reason = ""
        self.prm = Parameters(config, profile, vehicle, self._emit)
        self.params = self.prm.values  # name -> ParamValue (the autopilot's, or a config fallback)
        self.lockstep: bool | None = False  # None: the vehicle may be lockstep, probe it
        self.history: list[tuple[float, Phase, str, Phase]] = []
        self._started = False
        self.cmds = Commands(config.command_retry_s, config.command_attempts, self.tel, self._emit)
        self.watch = PreflightWatch(config, profile, vehicle, self._emit)
        self.hold_msg = None  # the position target a hold in offboard streams (hold_by_position_target)
        self.hold_here = HoldWhereBraked(self)  # PX4: Hold's target moved to where it braked
        self._ground_since = None  # since when the autopilot has said ON_GROUND
        self._disarm_retry_t = None  # when to ask again after a refused disarm
        self._arm_retry_t = None  # when to ask again after a refused arm (within preflight's time)
        self.t0 = None  # when the mission started
        self._arm_mode_pending = False
        self._setpoints_sent = 0
        self._first_setpoint_t = None
        self._tracked = False
        self._loop_ready = not config.wait_for_loop
        self._phase_hb_count = 0
        self._offboard_seen = False  # a heartbeat in TRACKING has said offboard
        self._stale_noted = False
        self._low_since = None
        self._land_ok_t, self._relands = None, 0  # NAV_LAND accepted at; sent again after a late hold
        self._interrupts = 0
        self._out: list = []

    # Older names for the command protocol's answers (kept for callers that inspect them)
    @property
    def lockstep_rate_ok(self) -> bool:
        return self.prm.lockstep_rate_ok

    @lockstep_rate_ok.setter
    def lockstep_rate_ok(self, ok: bool) -> None:
        self.prm.lockstep_rate_ok = ok

    @property
    def _cmd_done(self) -> dict:
        return self.cmds.done

    @property
    def _cmd_failed(self) -> dict:
        return self.cmds.failed

    # ---------------------------------------------------------------- inputs

    @property
    def done(self) -> bool:
        return self.phase is Phase.DONE

    @property
    def setpoints(self) -> SetpointMode:
        ph = self.phase
        if ph in (P.PRIMING, P.OFFBOARD_REQUEST):
            return SetpointMode.NEUTRAL
        if ph is P.TRACKING:
            return SetpointMode.TRACK
        if ph in (P.HOLD_REQUEST, P.HOLDING) and self.hold_msg is not None and self._offboard_now():
            return SetpointMode.HOLD_POSITION
        if ph is P.HOLD_REQUEST and self._offboard_now() and self.profile.offboard_needs_stream:
            return SetpointMode.TRACK if self._tracked else SetpointMode.NEUTRAL
        return SetpointMode.NONE

    def handle(self, msg, now: float) -> list:
        """Feed one decoded message from the link."""
        kind = msg.get_type()
        if kind in _TELEMETRY_ONLY:
            # The bulk of the traffic: kept for the next tick, no phase logic per message.
            self.tel.update(msg, now)
            return self._drain()
        if self.tel.update(msg, now):
            if kind == "STATUSTEXT" and self.tel.statustexts[-1][1] <= mavlink2.MAV_SEVERITY_WARNING:
                text = self.tel.statustexts[-1][2]
                # Asking for a parameter that only the bundled vehicle has is expected to fail.
                if not any(f"'{name}'" in text for name in OPTIONAL_PARAMS):
                    self._emit(Notice(f"autopilot: {text}", "warn"))
                self.prm.on_text(text)
        elif msg.get_srcSystem() == self.vehicle.sysid:
            if kind == "COMMAND_ACK":
                self.cmds.on_ack(msg, now)
            elif kind == "PARAM_VALUE":
                self.prm.on_value(msg, now)
        return self._step(now)

    def tick(self, now: float) -> list:
        """Call every loop iteration: resends, timeouts and phase progress."""
        return self._step(now)

    def setpoint_sent(self, now: float) -> None:
        self._setpoints_sent += 1
        if self._first_setpoint_t is None:
            self._first_setpoint_t = now

    def interrupt(self, now: float, what: str = "Ctrl-C") -> list:
        """The operator wants out. First time: hold and land. Second time: leave now."""
        self._interrupts += 1
        if self.done:
            return []
        if self._interrupts == 1:
            self._abort(now, Outcome.INTERRUPTED, f"{what}: handing the vehicle to hold and landing (again to leave at once)")
        else:
            landed = self.tel.landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND or not self.tel.armed
            out = Outcome.INTERRUPTED if landed else Outcome.INTERRUPTED_UNCONFIRMED
            self._finish(now, "give_up", out, f"{what} again: leaving without waiting for the landing")
        return self._step(now)

    def link_lost(self, now: float, detail: str) -> list:
        if self.done:
            return []
        # Best effort, in case only the downlink died: ask for hold then land. No more
        # setpoints: their absence is what triggers the autopilot's offboard-loss failsafe.
        if self.phase not in (P.PREFLIGHT,):
            self._emit(Send(self.profile.set_hold(self.vehicle)))
            self._emit(Send(self.profile.land(self.vehicle)))
        self._finish(now, "link_lost", Outcome.LINK_LOST, detail)
        return self._drain()

    @property
    def params_done(self) -> bool:
        """Every parameter read (or given up on) and the lockstep rate settled."""
        return self.prm.done

    @property
    def loop_is_ready(self) -> bool:
        return self._loop_ready

    def loop_ready(self, now: float) -> list:
        self._loop_ready = True
        return self._step(now)

    def fault(self, now: float, detail: str) -> list:
        """The companion cannot go on flying (e.g. the controller keeps producing non-finite
        output): hand the vehicle to hold and land it."""
        self._abort(now, Outcome.ABORTED, detail)
        return self._step(now)

    # ---------------------------------------------------------------- internals

    def _emit(self, action) -> None:
        self._out.append(action)

    def _drain(self) -> list:
        out, self._out = self._out, []
        return out

    def _go(self, now: float, event: str) -> None:
        nxt = TRANSITIONS.get((self.phase, event))
        if nxt is None:
            raise IllegalTransition(self.phase, event)
        self.history.append((now, self.phase, event, nxt))
        prev = self.phase
        self.phase, self.phase_t = nxt, now
        self._phase_hb_count = self.tel.heartbeat_count
        self.cmds.pending = None
        if prev is not nxt:
            self._emit(Notice(f"{prev.value} -> {nxt.value} ({event})"))
            self._enter(now, prev)

    def _finish(self, now: float, event: str, outcome: Outcome, reason: str) -> None:
        self.outcome, self.reason = outcome, reason
        self._go(now, event)
        level = "info" if outcome is Outcome.COMPLETED else "error"
        self._emit(Notice(reason, level))
        self._emit(Finished(outcome, reason))

    def _abort(self, now: float, outcome: Outcome, reason: str) -> None:
        if self.abort_outcome is None:
            self.abort_outcome, self.abort_reason = outcome, reason
        if self.phase is P.PREFLIGHT:
            self._finish(now, "abort", outcome, reason)
            return
        level = "warn" if outcome is Outcome.INTERRUPTED else "error"
        self._emit(Notice(reason, level))
        if self.phase is P.TRACKING:
            self._emit(StopTrajectory(now))
        # (ARMING goes to DISARMING even if no heartbeat says armed yet: the arm command may
        # have been accepted on the way.)
        if (self.phase, "abort") in TRANSITIONS and self.phase not in (P.LANDING, P.DISARMING, P.HOLD_REQUEST):
            self._go(now, "abort")

    def _offboard_now(self) -> bool:
        hb = self.tel.heartbeat
        return hb is not None and self.profile.is_offboard(hb)

    def _resend(self, now: float) -> None:
        self.cmds.resend(now)
        self.prm.resend(now)

    def _enter(self, now: float, prev: Phase) -> None:
        v, pr, cfg = self.vehicle, self.profile, self.cfg
        ph = self.phase
        if ph is P.ARMING:
            hb = self.tel.heartbeat
            mode_msg = pr.arm_mode(v)
            if mode_msg is not None and not self.tel.armed and not (hb is not None and pr.is_arm_mode(hb)):
                # ArduPilot: GUIDED first (it takes off only armed in GUIDED)
                self._arm_mode_pending = True
                self.cmds.request(now, mavlink2.MAV_CMD_DO_SET_MODE, mode_msg)
            elif not self.tel.armed:
                self.cmds.request(now, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, pr.arm(v, True))
        elif ph is P.TAKEOFF:
            # Heights from here are from where the vehicle armed, not the estimator's origin.
            self.tel.mark_takeoff_point()
            # (PX4's MIS_TAKEOFF_ALT was confirmed in preflight: NAV_TAKEOFF climbs to it)
            self.cmds.request(now, mavlink2.MAV_CMD_NAV_TAKEOFF, pr.takeoff(v, cfg.takeoff_alt_m))
        elif ph is P.OFFBOARD_REQUEST:
            self.cmds.request(now, mavlink2.MAV_CMD_DO_SET_MODE, pr.set_offboard(v))
        elif ph is P.TRACKING:
            self._tracked = True
            self._emit(StartTrajectory(now, self.tel.position_nwu(), self.tel.yaw_nwu()))
        elif ph is P.HOLD_REQUEST:
            p, a = self.tel.position, self.tel.attitude
            if pr.hold_by_position_target and p is not None and a is not None and self._offboard_now():
                # Hold where it is now, staying in offboard: no mode that waits for a pilot.
                self.hold_msg = position_target(v, p.x, p.y, p.z, a.yaw)
            else:  # not in offboard (an abort before it): the autopilot's own hold mode
                self.cmds.request(now, mavlink2.MAV_CMD_DO_SET_MODE, pr.set_hold(v))
        elif ph is P.LANDING:
            self.cmds.request(now, mavlink2.MAV_CMD_NAV_LAND, pr.land(v))
        elif ph is P.DISARMING:
            # Sent even if the last heartbeat said disarmed: it may predate an accepted arm
            # command, and disarming a disarmed vehicle is harmless.
            self.cmds.request(now, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, pr.arm(v, False))

    def _start(self, now: float) -> None:
        self._started = True
        self.phase_t = now
        self.t0 = now
        self.watch.start(now)
        self.prm.request_all(now)

    def param(self, name: str) -> float | None:
        return self.prm.value(name)

    def _step(self, now: float) -> list:
        if not self._started:
            self._start(now)
        if self.done:
            return self._drain()
        self._resend(now)
        ph, t, cfg = self.phase, self.tel, self.cfg
        age = now - self.phase_t

        if ph is P.PREFLIGHT:
            prm = self.prm
            if not prm.pending and not prm.resolved:
                prm.resolve()
                self.lockstep = prm.start_lockstep(now)
                why = prm.start_thrust_fix(now)
                if why is not None:
                    self._finish(now, "abort", Outcome.NOT_CONFIGURED, why)
                    return self._drain()
            why = prm.fix_failed()
            failed = (True, why) if why is not None else prm.takeoff_alt_failed(now)
            if failed is not None:  # a write the flight needs was refused or never confirmed
                self._finish(now, "abort", Outcome.REFUSED if failed[0] else Outcome.ABORTED, failed[1])
                return self._drain()
            if prm.lockstep_refused():
                if self.lockstep:
                    self._finish(now, "abort", Outcome.ABORTED,
                                 f"preflight failed: the lockstep vehicle refused QL_LOCKSTEP_HZ="
                                 f"{cfg.rate_hz:g} (lockstep needs 1000/N Hz: 50, 100, 200, 250, 500)")
                    return self._drain()
                self._emit(Notice(f"the vehicle refused QL_LOCKSTEP_HZ={cfg.rate_hz:g} (lockstep "
                                  f"needs 1000/N Hz): no lockstep at this rate", "warn"))
            problems = preflight_problems(self, now)
            why = None if problems else self.profile.setpoint_refusal(cfg.setpoint, t.version)
            blocking, info = readiness(t, now)
            if why is not None:
                self._finish(now, "abort", Outcome.NOT_CONFIGURED, why)
            elif not problems and not blocking:
                airborne = t.armed and (t.landed_state == mavlink2.MAV_LANDED_STATE_IN_AIR or t.alt_m > 0.5)
                if airborne and not t.ground_known:
                    self._emit(Notice("already flying and no HOME_POSITION: heights are from the "
                                      "estimator's origin", "warn"))
                # on the ground, PX4's take-off altitude is written and confirmed first
                if airborne or prm.takeoff_alt_confirmed(now, cfg.takeoff_alt_m):
                    self._go(now, "ready_in_air" if airborne else "ready_on_ground")
            elif age > cfg.preflight_timeout_s:
                # Only the autopilot's own pre-arm checks left: it refuses to arm.
                out = Outcome.ABORTED if problems else Outcome.REFUSED
                self._finish(now, "abort", out, f"preflight checks failed after {cfg.preflight_timeout_s:g} s: "
                             + "; ".join(problems + blocking + info))
            else:
                self.watch.tick(now, t, problems + blocking, info)

        elif ph is P.ARMING and self._arm_mode_pending:
            ok, why = self.cmds.result(mavlink2.MAV_CMD_DO_SET_MODE)
            fresh_hb = self.tel.heartbeat_count > self._phase_hb_count
            if ok or (fresh_hb and self.profile.is_arm_mode(t.heartbeat)):
                self._arm_mode_pending = False
                self.cmds.request(now, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, self.profile.arm(self.vehicle, True))
            elif ok is False:
                self._finish(now, "give_up", self.cmds.refusal(), f"the mode change before arming was {self.cmds.refused_word()}: {why}")

        elif ph is P.ARMING:
            ok, why = self.cmds.result(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM)
            if t.armed or ok:  # PX4 acknowledges once armed; the heartbeat comes at 1 Hz
                self._go(now, "armed")
            elif ok is False and not self.cmds.last_unanswered and now + cfg.arm_retry_s - self.t0 < cfg.preflight_timeout_s:
                # As a pilot would: an estimator just ready can still fail a check for a few
                # seconds (PX4: "vertical velocity unstable"); ask again until preflight's time is up.
                self._emit(Notice(f"arming refused ({why}): trying again in {cfg.arm_retry_s:g} s "
                                  f"(until {cfg.preflight_timeout_s:g} s after the start)", "warn"))
                self._arm_retry_t = now + cfg.arm_retry_s
            elif ok is False:
                self._finish(now, "give_up", self.cmds.refusal(), f"arming {self.cmds.refused_word()}: {why}")
            elif self._arm_retry_t is not None and now >= self._arm_retry_t:
                self._arm_retry_t = None
                self.phase_t = now  # the "never reported armed" wait starts again
                self.cmds.request(now, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, self.profile.arm(self.vehicle, True))
            elif self._arm_retry_t is None and age > cfg.command_retry_s * (cfg.command_attempts + 1):
                self._finish(now, "give_up", Outcome.REFUSED, "arming: accepted but the vehicle never reported armed")

        elif ph is P.TAKEOFF:
            ok, why = self.cmds.result(mavlink2.MAV_CMD_NAV_TAKEOFF)
            if ok is False:
                self._abort(now, self.cmds.refusal(), f"takeoff {self.cmds.refused_word()}: {why}")
            elif t.alt_m >= 0.9 * cfg.takeoff_alt_m and (
                    t.landed_state == mavlink2.MAV_LANDED_STATE_IN_AIR  # takeoff done (5 Hz)
                    or (self.tel.heartbeat_count > self._phase_hb_count and not self.profile.is_takeoff(t.heartbeat))):
                self._go(now, "at_altitude")
            elif not t.armed and self.tel.heartbeat_count > self._phase_hb_count:
                self._finish(now, "give_up", Outcome.ABORTED, "takeoff: the vehicle disarmed")
            elif age > cfg.takeoff_timeout_s:
                self._abort(now, Outcome.ABORTED,
                            f"takeoff did not reach {0.9 * cfg.takeoff_alt_m:.2f} m within {cfg.takeoff_timeout_s:g} s (at {t.alt_m:.2f} m)")

        elif ph is P.PRIMING:
            if not self.profile.offboard_needs_stream:
                self._go(now, "primed")  # ArduPilot's GUIDED takes setpoints at once
            elif (self._first_setpoint_t is not None and self._setpoints_sent >= cfg.priming_min
                    and now - max(self._first_setpoint_t, self.phase_t) >= cfg.priming_s):
                self._go(now, "primed")
            elif age > cfg.priming_s + 5.0:
                self._abort(now, Outcome.ABORTED, f"no setpoints were streamed within "
                                                  f"{cfg.priming_s + 5.0:g} s: not requesting offboard")

        elif ph is P.OFFBOARD_REQUEST:
            ok, why = self.cmds.result(mavlink2.MAV_CMD_DO_SET_MODE)
            # PX4 switches mode before it acknowledges, so an accepted ack is confirmation.
            if ok or self._offboard_now():
                self._go(now, "offboard")
            elif ok is False:
                self._abort(now, self.cmds.refusal(), f"offboard {self.cmds.refused_word()}: {why}")

        elif ph is P.TRACKING:
            # Only a heartbeat sent after the switch can say the autopilot has left offboard.
            # PX4 can put one on the wire just after its accepted ack that still names the old
            # mode (measured: LOITER 8 ms after the ack): a first heartbeat that close to the
            # switch, before any has said offboard, waits for the next one to decide.
            fresh = self.tel.heartbeat_count > self._phase_hb_count
            if fresh and self._offboard_now():
                self._offboard_seen = True
            stale_first = (not self._offboard_seen and self.tel.heartbeat_count == self._phase_hb_count + 1
                           and t.heartbeat_t - self.phase_t < self.profile.stale_heartbeat_s)
            if fresh and stale_first and not self._offboard_now() and not self._stale_noted:
                self._stale_noted = True
                self._emit(Notice(f"a heartbeat {1e3 * (t.heartbeat_t - self.phase_t):.0f} ms after the "
                                  f"accepted switch still says {self.profile.mode_name(t.heartbeat)}: "
                                  f"the next one decides"))
            if fresh and not stale_first and not self._offboard_now():
                mode = self.profile.mode_name(t.heartbeat) if t.heartbeat else "?"
                texts = t.texts_since(now - 2.0)
                self._emit(StopTrajectory(now))
                self._finish(now, "took_over", Outcome.TOOK_OVER,
                             f"the autopilot left offboard by itself (now {mode})"
                             + (": " + "; ".join(texts) if texts else ""))
            elif age >= cfg.duration_s:
                self._emit(StopTrajectory(now))
                self._go(now, "trajectory_done")

        elif ph is P.HOLD_REQUEST:
            ok, why = self.cmds.result(mavlink2.MAV_CMD_DO_SET_MODE)
            fresh_hb = self.tel.heartbeat_count > self._phase_hb_count
            if self.hold_msg is not None and self._offboard_now():
                self._go(now, "holding")  # streaming the position target (SetpointMode.HOLD_POSITION)
            elif self.hold_msg is None and (ok or (fresh_hb and self.profile.is_hold(t.heartbeat))):
                self._go(now, "holding")
            elif ok is False or age > cfg.command_retry_s * (cfg.command_attempts + 1):
                self._emit(Notice(f"hold not confirmed ({why or 'no hold mode reported'}): landing directly", "warn"))
                self._go(now, "hold_failed")

        elif ph is P.HOLDING:
            hold = 0.5 if self.abort_outcome is not None else cfg.hold_s
            if self.profile.hold_reposition and self.hold_msg is None:
                self.hold_here.tick(now)
            if age >= hold:
                self._go(now, "hold_done")

        elif ph is P.LANDING:
            ok, why = self.cmds.result(mavlink2.MAV_CMD_NAV_LAND)
            if ok is False:
                self._emit(Notice(f"land command failed ({why}): retrying", "warn"))
                self.cmds.request(now, mavlink2.MAV_CMD_NAV_LAND, self.profile.land(self.vehicle))
            elif ok and self._land_ok_t is None:
                self._land_ok_t = now
            elif ok and self._relands < cfg.command_attempts and self.hold_here.put_back_in_hold(now, self._land_ok_t):
                self._relands, self._land_ok_t = self._relands + 1, None
                self._emit(Notice("the autopilot is back in hold during the landing (our hold target "
                                  "arrived after NAV_LAND): landing again", "warn"))
                self.cmds.request(now, mavlink2.MAV_CMD_NAV_LAND, self.profile.land(self.vehicle))
            # Landed: the autopilot says so, or (if it sends no EXTENDED_SYS_STATE) the vehicle
            # has sat within 5 cm of the ground, not moving, for a second.
            p = t.position
            low = p is not None and t.alt_m < 0.05 and abs(p.vz) < 0.1
            self._low_since = (self._low_since if self._low_since is not None else now) if low else None
            on_ground = t.landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND
            self._ground_since = (self._ground_since if self._ground_since is not None else now) if on_ground else None
            if not t.armed and self.tel.heartbeat_count > self._phase_hb_count:
                self._complete(now, "disarmed")  # the autopilot disarmed by itself: done
            elif ((self._ground_since is not None and now - self._ground_since >= cfg.landed_hold_s)
                  or (self._low_since is not None and now - self._low_since >= 1.0)):
                self._go(now, "landed")
            elif age > cfg.landing_timeout_s:
                self._finish(now, "give_up", self.abort_outcome or Outcome.ABORTED,
                             f"landing not confirmed within {cfg.landing_timeout_s:g} s (at {t.alt_m:.2f} m)")

        elif ph is P.DISARMING:
            ok, why = self.cmds.result(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM)
            on_ground = t.landed_state in (mavlink2.MAV_LANDED_STATE_ON_GROUND, mavlink2.MAV_LANDED_STATE_UNDEFINED)
            if ok or (not t.armed and self.tel.heartbeat_count > self._phase_hb_count):
                self._complete(now, "disarmed")
            elif ok is False:
                # ArduCopter refuses until its land detector is sure, then disarms by itself.
                if self._disarm_retry_t is None:
                    self._emit(Notice(f"disarm refused ({why}): waiting for the autopilot to disarm by itself, "
                                      f"asking again every {cfg.disarm_retry_s:g} s while it reports on the ground"))
                self._disarm_retry_t = now + cfg.disarm_retry_s
            elif self._disarm_retry_t is not None and now >= self._disarm_retry_t and on_ground:
                self._disarm_retry_t = now + cfg.disarm_retry_s
                self.cmds.request(now, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, self.profile.arm(self.vehicle, False))
            elif age > cfg.disarm_timeout_s:
                self._finish(now, "disarm_failed", self.abort_outcome or Outcome.ABORTED,
                             f"still armed {cfg.disarm_timeout_s:g} s after landing ({why or 'no disarm reported'}): "
                             f"disarm it from the ground station")
        return self._drain()

    def _complete(self, now: float, event: str) -> None:
        if self.abort_outcome is not None:
            reason = self.abort_reason
            if self.abort_outcome is Outcome.INTERRUPTED:
                reason = "interrupted: handed to hold, landed and disarmed"
            self._finish(now, event, self.abort_outcome, reason)
        else:
            self._finish(now, event, Outcome.COMPLETED, Outcome.COMPLETED.meaning)
