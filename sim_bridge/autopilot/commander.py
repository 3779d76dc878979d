"""The commander: arming, modes and failsafes (PX4's commander; ArduCopter's arming checks,
set_mode and failsafes).

Every mode change is one entry of the personality's transition table (`fire`); firing an
event that is not in it raises IllegalTransition, and every request that would do so is
refused first with a COMMAND_ACK and a STATUSTEXT. `tick(now, state)` runs at the control
rate: crash handling, the land detector with auto-disarm, and PX4's offboard-loss failsafe
(Hold, then LAND after QL_OF_LAND_T).
"""
from __future__ import annotations

import math

from .common import (ACCEPTED, DENIED, FAILED, NAN, SEV_CRITICAL, SEV_INFO, TEMP_REJECTED,
                     IllegalTransition, as_int, mavlink)
from ..personality import LAND_DETECTOR_TRIGGER_S, REQUEST_EVENT, Event, Mode, ModeRefusal
from ..physics import tilt_rad


class Commander:
    def __init__(self, ap):
        self.ap = ap  # the Autopilot: personality, state, parameters, navigator, setpoints, outbox
        self.pers = ap.pers
        self.reset()

    def reset(self) -> None:
        self.mode = self.pers.boot_mode
        self.armed = False
        self.failsafe = False
        self.reboot_requested = False
        self._armed_at = 0.0
        self._took_off = False
        self._landed_since: float | None = 0.0
        self._crash_reported = False
        self._failsafe_land_at = math.inf

    # ------------------------------------------------------------------ the mode table

    def fire(self, event: Event) -> Mode:
        """Apply one transition of the personality's table; raises IllegalTransition if it has none."""
        to = self.pers.transitions.get((self.mode, event))
        if to is None:
            raise IllegalTransition(self.mode, event)
        self.mode = to
        return to

    def can(self, event: Event) -> bool:
        return (self.mode, event) in self.pers.transitions

    @property
    def custom_mode(self) -> int:
        return self.pers.custom_mode(self.mode)

    @property
    def mode_name(self) -> str:
        return self.pers.mode_name(self.mode)

    def clear_failsafe(self) -> None:
        self.failsafe = False
        self._failsafe_land_at = math.inf

    # ------------------------------------------------------------------ arming

    def cmd_arm_disarm(self, msg, link, now, p, frame):
        cmd = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
        pers, out = self.pers, self.ap.out
        if as_int(p[0]) not in (0, 1):
            out.ack(msg, link, cmd, DENIED, f"Arm/disarm: param1 must be 1 (arm) or 0 (disarm), not {p[0]}")
            return
        if p[0] == 1:
            reason = self.arming_refusal(now, p[1] in pers.force_arm)
            if reason:
                out.ack(msg, link, cmd, pers.arm_refused_result, reason)
                return
            if not self.armed:
                self._arm(now)
            out.ack(msg, link, cmd, ACCEPTED)
        else:
            if self.armed and p[1] not in pers.force_disarm and not self._may_disarm(now):
                force = int(min(pers.force_disarm))
                why = ("not landed" if not self.ap.state.landed else
                       f"the land detector is not sure yet ({LAND_DETECTOR_TRIGGER_S:g} s on the ground)")
                out.ack(msg, link, cmd, pers.arm_refused_result,
                        f"Disarming denied: {why} (param2={force} forces it)")
                return
            if self.armed:
                self.disarm("Disarmed by command", SEV_INFO)
            out.ack(msg, link, cmd, ACCEPTED)

    def _may_disarm(self, now: float) -> bool:
        """PX4: on the ground. ArduCopter (AP_Arming_Copter::disarm): only once its land
        detector is sure (ap.land_complete, LAND_DETECTOR_TRIGGER_S on the ground)."""
        if not self.ap.state.landed:
            return False
        if not (self.pers.disarm_needs_land_complete and self.ap.cfg.ardupilot.disarm_needs_land_complete):
            return True
        return self._landed_since is not None and now - self._landed_since >= LAND_DETECTOR_TRIGGER_S

    def arming_refusal(self, now: float, force: bool = False) -> str | None:
        """Why arming is refused now (the personality's wording), or None: the pre-arm and arm
        checks of PX4 / ArduCopter, reduced to what this vehicle can fail."""
        ap = self.ap
        s = ap.state
        text = self.pers.arm_text
        if s.crash_reason:
            return text("crashed", crash=s.crash_reason)
        if not self.can(Event.ARM):
            return text("mode", mode=self.mode_name)
        not_ready = ap.estimator.not_ready_reason(now)
        if not_ready:  # not even forced: there is no position to fly with
            return text("estimator", why=not_ready)
        if self.mode is Mode.OFFBOARD and not ap.setpoints.fresh(now):
            return text("offboard_stream")
        if force:
            return None
        if not s.landed:
            return text("not_landed")
        tilt = math.degrees(tilt_rad(s.x[6], s.x[7]))
        limit = ap.q("arm_tilt_deg")
        if tilt > limit:
            return text("tilt", tilt=tilt, limit=limit)
        if ap.battery.remaining() < 0.10:
            return text("battery", pct=100 * ap.battery.remaining())
        return None

    def _arm(self, now):
        self.fire(Event.ARM)
        self.armed = True
        self._armed_at = now
        landed = self.ap.state.landed
        self._took_off = not landed
        # on the ground since before arming: the land detector is already sure
        self._landed_since = -math.inf if landed else None
        # recapture targets with the vehicle as it is now (a pending takeoff keeps its altitude)
        nav = self.ap.navigator
        nav.enter_mode(self.mode, now, nav.takeoff_alt_up)
        self.ap.out.statustext(SEV_INFO, f"Armed in {self.mode_name}")

    def disarm(self, text: str, severity: int) -> None:
        self.fire(Event.DISARM)
        self.armed = False
        self.clear_failsafe()
        self.ap.out.statustext(severity, text)

    # ------------------------------------------------------------------ modes

    def cmd_set_mode(self, msg, link, now, p, frame):
        want = self.pers.decode_do_set_mode(p)
        if as_int(p[0]) is None or want is None:
            self.ap.out.ack(msg, link, mavlink.MAV_CMD_DO_SET_MODE, DENIED,
                            self.pers.do_set_mode_usage_text.format(p0=p[0], p1=p[1]))
            return
        self.set_mode(msg, link, now, as_int(p[0]), want, mavlink.MAV_CMD_DO_SET_MODE)

    def on_set_mode_message(self, msg, link, now):
        want = self.pers.decode_set_mode(msg.custom_mode)
        self.set_mode(msg, link, now, msg.base_mode, want, self.pers.set_mode_ack_command)

    def set_mode(self, msg, link, now, base_mode, want, ack_command):
        """`want`: the Mode the personality decoded, or its ModeRefusal."""
        out = self.ap.out
        if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            out.ack(msg, link, ack_command, DENIED, self.pers.no_custom_flag_text)
            return
        if isinstance(want, ModeRefusal):
            out.ack(msg, link, ack_command, want.result, want.text)
            return
        reason = self.mode_refusal(want, now)
        if reason:
            out.ack(msg, link, ack_command, self.pers.mode_refused_result,
                    self.pers.mode_refused_text(want, reason))
            return
        self.request_mode(want, now)
        out.ack(msg, link, ack_command, ACCEPTED)

    def mode_refusal(self, want: Mode, now: float) -> str | None:
        s = self.ap.state
        if s.crash_reason and want not in (Mode.HOLD, self.pers.boot_mode):
            return "crashed"
        if want in self.pers.position_modes and not self.ap.estimator.ready(now):
            return "requires position"
        if want is Mode.OFFBOARD and not self.ap.setpoints.fresh(now):
            return "no setpoints (stream one at > 2 Hz first)"
        if want is Mode.RTL and s.landed:
            return "landed"
        if want is Mode.STABILIZE and self.armed and not s.landed:
            # ArduCopter would take the pilot's throttle: this vehicle has no RC, so it would fall
            return "no RC input: the bundled vehicle has no pilot throttle in flight"
        return None

    def request_mode(self, want: Mode, now: float, takeoff_alt_up: float = NAN) -> None:
        """A user's mode change (already checked): clears the failsafe. Asking for the mode the
        vehicle shows already changes nothing (ArduPilot: GUIDED during GUIDED's takeoff)."""
        self.clear_failsafe()
        if want is not Mode.TAKEOFF and self.pers.custom_mode(want) == self.custom_mode:
            return
        shown = self.mode_name
        self.fire(REQUEST_EVENT[want])
        nav = self.ap.navigator
        nav.enter_mode(want, now, takeoff_alt_up)
        if self.mode_name != shown:
            self.ap.out.statustext(SEV_INFO, f"Mode {self.mode_name}")
        elif want is Mode.TAKEOFF:  # ArduPilot: GUIDED's takeoff
            self.ap.out.statustext(SEV_INFO, f"Takeoff: climbing to {nav.takeoff_alt_up:.1f} m above home")

    def cmd_takeoff(self, msg, link, now, p, frame):
        ap = self.ap
        out = ap.out
        cmd = mavlink.MAV_CMD_NAV_TAKEOFF
        alt = p[6]
        home = ap.cfg.home.alt_m
        up = NAN
        if self.pers.takeoff_alt_relative:
            # ArduCopter: param7 above home; only armed, landed and in GUIDED (do_user_takeoff)
            why = None
            if not self.armed:
                why = "not armed (arm in GUIDED first)"
            elif self.mode is not Mode.GUIDED:
                why = f"{self.mode_name} has no user takeoff (use GUIDED)"
            elif not ap.state.landed:
                why = "already flying"
            elif not (math.isfinite(alt) and alt >= 0.5):
                why = f"altitude {alt} m above home must be at least 0.5 m"
            if why:
                out.ack(msg, link, cmd, FAILED, f"Takeoff failed: {why}")
                return
            up = alt
        elif not math.isnan(alt):  # NaN: MIS_TAKEOFF_ALT; infinite or beyond pos_max_m: refused
            up = alt - home
            if not (math.isfinite(up) and up <= ap.cfg.limits.pos_max_m):
                out.ack(msg, link, cmd, DENIED, f"Takeoff denied: altitude {alt:g} m AMSL is absurd "
                        f"(at most {ap.cfg.limits.pos_max_m:g} m above home)")
                return
            if up < 0.5:
                out.ack(msg, link, cmd, DENIED, f"Takeoff denied: altitude {alt:.1f} m AMSL is "
                        f"less than 0.5 m above home ({home:.1f} m AMSL)")
                return
        reason = self.mode_refusal(Mode.TAKEOFF, now)
        if reason:
            out.ack(msg, link, cmd, TEMP_REJECTED, f"Takeoff denied: {reason}")
            return
        self.request_mode(Mode.TAKEOFF, now, up)
        out.ack(msg, link, cmd, ACCEPTED)

    def cmd_land(self, msg, link, now, p, frame):
        self.request_mode(Mode.LAND, now)
        self.ap.out.ack(msg, link, mavlink.MAV_CMD_NAV_LAND, ACCEPTED)

    def cmd_rtl(self, msg, link, now, p, frame):
        out = self.ap.out
        reason = self.mode_refusal(Mode.RTL, now)
        if reason:
            out.ack(msg, link, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, TEMP_REJECTED, f"RTL denied: {reason}")
            return
        self.request_mode(Mode.RTL, now)
        out.ack(msg, link, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, ACCEPTED)

    def cmd_reboot(self, msg, link, now, p, frame):
        out = self.ap.out
        cmd = mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN
        if as_int(p[0]) != 1:
            out.ack(msg, link, cmd, mavlink.MAV_RESULT_UNSUPPORTED, None)
            out.statustext(SEV_INFO, "Only autopilot reboot (param1=1) is supported")
            return
        if self.armed:
            out.ack(msg, link, cmd, TEMP_REJECTED, "Reboot denied: vehicle is armed")
            return
        out.ack(msg, link, cmd, ACCEPTED)
        out.statustext(SEV_INFO, "Rebooting: vehicle back at home, at rest")
        self.reboot_requested = True

    # ------------------------------------------------------------------ time

    def tick(self, now: float, state) -> bool:
        """Crash, land detector, auto-disarm and failsafes at the control rate. False when
        the motors must be off (disarmed)."""
        ap = self.ap
        out = ap.out
        if state.crash_reason and not self._crash_reported:
            self._crash_reported = True
            if self.armed:
                self.disarm(f"Crash: {state.crash_reason}; disarmed", SEV_CRITICAL)
            else:
                out.statustext(SEV_CRITICAL, f"Crash: {state.crash_reason}")
            if self.mode is not self.pers.boot_mode:
                self.fire(REQUEST_EVENT[self.pers.boot_mode])
            ap.navigator.hold_on_ground = True
        if not self.armed:
            return False
        # land detector (the physics' ground contact) and auto-disarm
        if state.landed:
            if self._landed_since is None:
                self._landed_since = now
        else:
            self._landed_since = None
            self._took_off = True
        if self._landed_since is not None:
            delay = self.pers.auto_disarm_after_s(self.mode, self._took_off, ap.params)
            since = self._landed_since if self._took_off else self._armed_at
            if delay is not None and now - since >= delay:
                self.disarm("Landing detected: auto-disarmed" if self._took_off
                            else f"Auto-disarmed: no takeoff within {delay:g} s of arming", SEV_INFO)
                return False
        # PX4 offboard loss -> hold -> land
        params = ap.params
        if self.mode is Mode.OFFBOARD and now - ap.setpoints.last_t_s > params["COM_OF_LOSS_T"]:
            self.fire(Event.OFFBOARD_LOST)
            self.failsafe = True
            ap.navigator.enter_mode(Mode.HOLD, now)
            delay = params["QL_OF_LAND_T"]
            self._failsafe_land_at = now + delay
            out.statustext(SEV_CRITICAL, f"Failsafe: offboard setpoints lost for > "
                           f"{params['COM_OF_LOSS_T']:g} s: Hold, landing in {delay:g} s")
        if self.failsafe and self.mode is Mode.HOLD and now >= self._failsafe_land_at:
            self.fire(Event.FAILSAFE_LAND)
            self._failsafe_land_at = math.inf
            ap.navigator.enter_mode(Mode.LAND, now)
            out.statustext(SEV_CRITICAL, "Failsafe: landing")
        return True
