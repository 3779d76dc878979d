"""The offboard flight: a fixed-rate loop that turns telemetry into setpoints.

Each tick:
  1. the newest ATTITUDE (FRD body rates) and LOCAL_POSITION_NED become a `State` in NWU with
     Euler-angle rates (quadlink.companion.state); in real time that state is predicted
     forward to when the setpoint will act (telemetry age from time_boot_ms, the setpoint's
     trip from TIMESYNC: quadlink.companion.predict); the log keeps the measured state;
  2. the controller runs on it against the anchored reference;
  3. its command becomes one setpoint message (quadlink.companion.setpoints): a non-finite
     value never leaves the process (the last safe setpoint is sent instead).

Clocks. Real time: the companion's clock is time.monotonic; ticks sit on absolute deadlines
(quadlink.companion.timing). Lockstep (quadlink.companion.lockstep): the companion's clock is
the vehicle's simulated time. Link loss is always judged on the wall clock.

Telemetry older than `stale_s` (a few periods) makes the loop repeat the last safe setpoint
instead of running the controller on old data; older than the autopilot's offboard-loss
timeout (COM_OF_LOSS_T) it is a lost link: the mission stops streaming, asks for hold and
land, and the flight ends with Outcome.LINK_LOST.

`fly(FlyConfig) -> FlightResult` is what `quadlink fly` and the tests call.
"""
from __future__ import annotations

import gc
import math
import time

from pymavlink.dialects.v20 import common as mavlink2

from controllers.types import Command, NonFiniteInput, Reference, State

from quadlink.base.stats import Distribution, Intervals
from quadlink.companion import report
from quadlink.companion.actions import Finished, Notice, Send, SetpointMode, StartTrajectory, StopTrajectory
from quadlink.companion.connection import connect_autopilot, mission_for, warn_if_signed
from quadlink.companion.flightlog import CSV_NAME, TLOG_NAME, FlightCsv, TlogWriter
from quadlink.companion.flyconfig import FlightResult, FlyConfig
from quadlink.companion.hover import HoverLearner, learn_hover
from quadlink.companion.interrupts import Interrupts
from quadlink.companion.lockstep import probe_lockstep, run_lockstep, switch_off_unused_streams
from quadlink.companion.mission import Mission
from quadlink.companion.monitor import FlightMonitor
from quadlink.companion.outcome import Outcome
from quadlink.companion.predict import ClockOffset, RoundTrip, estimate_age, predicted_state
from quadlink.companion.restore import restore_at_end
from quadlink.companion.setpoints import (SETPOINT_LEVELS, NonFiniteSetpoint, SetpointEncoder, ThrustScale,
                                          TorqueScale, desired_euler_rates, setup_loop)
from quadlink.companion.state import ReferenceClock, StateBuilder, state_from_telemetry
from quadlink.companion.trim import TrackIntegral
from quadlink.companion.truth import GroundTruth
from quadlink.companion.timing import LoopTiming, Scheduler, SpinTuner, fine_timer_slack, wait_until
from quadlink.companion.velocity import VelocityBlend
from quadlink.mavlink.boot import BootWatch
from quadlink.mavlink.link import Link, companion_heartbeat

# Importers of quadlink.companion.offboard find the flight's parts here too.
__all__ = ["SETPOINT_LEVELS", "Flight", "FlightResult", "FlyConfig", "LoopTiming",
           "NonFiniteSetpoint", "Outcome", "ReferenceClock", "Scheduler", "SetpointEncoder", "SpinTuner",
           "StateBuilder", "ThrustScale", "TorqueScale", "fine_timer_slack", "fly", "state_from_telemetry",
           "wait_until"]

NAN6 = (math.nan,) * 6


class Flight:
    """One `quadlink fly` run: link, mission, controller, log. `run()` returns a FlightResult."""

    def __init__(self, cfg: FlyConfig):
        self.cfg = cfg
        self.events: list[tuple[float, str, str]] = []
        self.wall0 = time.perf_counter()
        self.mono0 = time.monotonic()
        self.lock_steps = 0
        self.lock_base = None
        self.lockstep = False
        self.ref: ReferenceClock | None = None
        self.state_builder = StateBuilder()
        self._clock_msg = None
        self.last_safe = None  # (message, values)
        self.last_cmd: Command | None = None
        self.last_state: State | None = None
        self.last_update_t = None
        self.nonfinite_run = 0
        self.nonfinite_total = 0
        self._diverged = False  # the divergence guard fired (once)
        self.stale_ticks = 0
        self.lockstep_resends = 0
        # The log directory appears once an autopilot has answered (`_connect`): a failed
        # connect leaves nothing behind.
        self.csv = FlightCsv(cfg.log.path / CSV_NAME if cfg.log.path else None, deferred=True)
        self.tlog = TlogWriter(cfg.log.path / TLOG_NAME, deferred=True) if cfg.log.path else None
        self.logs_open = False
        self.truth = GroundTruth(cfg.log.truth, self.csv, self.say)  # the log's and metrics' only
        self.params_restored: list[dict] = []  # quadlink.companion.restore's report
        self.last_status_wall, self.last_status_bucket = 0.0, None
        self._next_hb = -math.inf
        self.finished: Finished | None = None
        self.ctrl = None
        self.link: Link | None = None
        self.mission: Mission | None = None
        self.boot: BootWatch | None = None  # the autopilot's clock, watched for a restart
        self.telemetry_wall = None  # wall time of the newest ATTITUDE or LOCAL_POSITION_NED
        self.clock_offset = ClockOffset(cfg.predict.window_s)
        self.round_trip = RoundTrip(cfg.predict.rtt_window_s)
        self._next_timesync = -math.inf
        self.out_of_order = 0  # telemetry older (time_boot_ms) than the one held: not used
        self.horizons = Distribution()  # prediction horizons used [s]
        self.monitor = FlightMonitor()  # the hold and the touchdown, from the autopilot's telemetry
        self.sched: Scheduler | None = None  # the real-time loop's
        self.wall_ticks: Intervals | None = None  # the lockstep loop's wall-clock steps
        self.last_err: float | None = None  # the newest tracking error [m]
        self.encoder: SetpointEncoder | None = None
        self.hover: HoverLearner | None = None  # the hover thrust learned in flight (--learn-hover)
        vt = cfg.compensation.velocity_from_position_s  # velocity's slow part from the position (0: off)
        self.vblend = VelocityBlend(vt) if vt > 0 else None
        self._vel_est = (math.nan,) * 3
        ki = cfg.compensation.track_integral_per_s  # an integral loop around the law (0: off; and with
        # position setpoints, where the autopilot's own controller is given the reference itself)
        self.trim = TrackIntegral(ki) if ki > 0 and cfg.mission.setpoint != "position" else None

    # -------------------------------------------------------------- clocks

    def now(self) -> float:
        """The companion's clock: monotonic, or simulated time while in lockstep."""
        if self.lockstep:
            return self.lock_base + self.lock_steps / self.cfg.mission.rate_hz
        return time.monotonic() - self.mono0

    def _ms(self) -> int:
        return int(1000.0 * self.now())

    # -------------------------------------------------------------- output

    def say(self, text: str, level: str = "info") -> None:
        self.events.append((self.now(), level, text))
        if self.cfg.notice is not None:
            self.cfg.notice(text, level)

    # -------------------------------------------------------------- setup

    def _make_controller(self):
        if self.cfg.controller_obj is not None:
            return self.cfg.controller_obj
        from quadlink.base.gains import build_controller
        law = self.cfg.law
        return build_controller(law.controller, self.cfg.model, switch=law.switch or None, path=law.gains or None)

    def run(self) -> FlightResult:
        cfg = self.cfg
        self.ctrl = self._make_controller()  # config errors before anything is connected
        with Interrupts(cfg.handle_signals) as intr:
            self.intr = intr
            try:
                self._connect()
                self._fly()
            except Exception as e:
                # A bug must not leave the vehicle in offboard with nobody streaming: ask for
                # hold and land (the offboard-loss failsafe would follow anyway), then re-raise.
                if self.mission is not None and self.link is not None and not self.mission.done:
                    v = self.mission.vehicle
                    for _ in range(2):
                        self.link.send(self.mission.profile.set_hold(v))
                        self.link.send(self.mission.profile.land(v))
                    self.say(f"internal error ({type(e).__name__}: {e}): asked the autopilot "
                             f"for hold and land", "error")
                raise
            finally:
                if self.link is not None:
                    restore_at_end(self)
                    self.link.close()
                self.truth.close()
                self.csv.close()
        return self._result()

    def _connect(self) -> None:
        cfg = self.cfg
        self.link, ident, early = connect_autopilot(cfg, self.tlog, self.say)
        self.mission = mission_for(cfg, ident, self.link.endpoint, self.say)
        if self.tlog is not None:
            self.tlog.open()
            self.csv.open()
            self.logs_open = True
        self.boot = BootWatch(ident.sysid, ident.compid)
        now = self.now()
        for m in early:
            for b in self.boot.feed(m, time.monotonic()):
                self.execute(self.mission.handle(b, now))
        warn_if_signed(cfg, early, self.say)

    # -------------------------------------------------------------- the loop

    def _on_message(self, msg) -> None:
        kind = msg.get_type()
        if kind in ("ATTITUDE", "LOCAL_POSITION_NED") and msg.get_srcSystem() == self.mission.vehicle.sysid:
            tel = self.mission.tel
            held = tel.attitude if kind == "ATTITUDE" else tel.position
            # A jittery link reorders: an older sample must not replace a newer one (a jump
            # back further is a restart, and BootWatch has stopped it before here).
            if held is not None and 0 < held.time_boot_ms - msg.time_boot_ms < 1000:
                self.out_of_order += 1
                return
            self.telemetry_wall = time.monotonic()
            self.clock_offset.add(self.now(), msg.time_boot_ms / 1000.0)
        elif kind == "TIMESYNC" and msg.tc1 != 0 and not self.lockstep:
            self.round_trip.add(self.now(), self.now() - msg.ts1 * 1e-9)
        self.execute(self.mission.handle(msg, self.now()))

    def drain(self) -> None:
        for m in self.received():
            self._on_message(m)
        self.check_restart()

    def received(self) -> list:
        """What the link believes, less anything from after an autopilot restart."""
        msgs = self.link.receive()
        if self.link.notices:
            for text, level in self.link.pop_notices():
                self.say(text, level)
        now = time.monotonic()
        believed = [b for m in msgs for b in self.boot.feed(m, now)]
        self.truth.feed(believed, self.mission.vehicle)
        return believed

    def check_restart(self) -> None:
        """An autopilot restart ends the flight as a telemetry loss: its state now is not
        the one the flight was built on, and its clock is a new timeline."""
        if self.boot.restart is not None and not self.mission.done:
            self.execute(self.mission.link_lost(self.now(), self.boot.restart.reason))

    def execute(self, actions) -> None:
        for a in actions:
            if isinstance(a, Send):
                self.link.send(a.msg)
            elif isinstance(a, Notice):
                self.say(a.text, a.level)
            elif isinstance(a, StartTrajectory):
                self.ref = ReferenceClock(self.cfg.trajectory, a.t_s, a.origin_w_m, a.yaw0_rad)
                self.ctrl.reset()
                self.state_builder.reset()
                self.last_update_t = None
                o = a.origin_w_m
                self.say(f"offboard: flying {self.cfg.trajectory_name} for {self.cfg.mission.duration_s:g} s "
                         f"from ({o[0]:.2f}, {o[1]:.2f}, {o[2]:.2f}) m NWU, heading "
                         f"{math.degrees(a.yaw0_rad):.0f} deg")
            elif isinstance(a, StopTrajectory):
                if self.ref is not None:
                    self.ref.freeze(a.t_s)
            elif isinstance(a, Finished):
                self.finished = a

    def _fly(self) -> None:
        ms = self.mission
        # Until the parameters are in, the wall clock (a lockstep vehicle paces itself in real
        # time until setpoints come). Then the loop sets itself up (thrust scale, lockstep
        # probe) and the rest of preflight runs in the loop proper, so that a lockstep
        # vehicle is stepped while its checks are made.
        self.execute(ms.tick(self.now()))
        while not ms.done and not ms.params_done:
            self.check_interrupts()
            self.heartbeat()
            self.link.wait(0.01)
            self.drain()
            self._check_link_preflight()
            self.execute(ms.tick(self.now()))
        if ms.done:
            return
        self._set_up_loop()
        if ms.done:
            return
        self.execute(ms.loop_ready(self.now()))
        # Everything allocated so far (modules, the controller, pymavlink's tables) moves to
        # the permanent generation: the collector then scans only what the loop allocates, and
        # its occasional full collections stop costing milliseconds mid-flight (measured: p99
        # lateness at 250 Hz 0.5-3 ms without, 0.01-0.2 ms with).
        gc.collect()
        gc.freeze()
        try:
            if ms.lockstep:
                run_lockstep(self)
            else:
                self._run_realtime()
        finally:
            gc.unfreeze()

    def _set_up_loop(self) -> None:
        ms = self.mission
        s = setup_loop(ms, self.cfg, self.say, self._ms)
        self.truth.request(self.link, ms, self.cfg.mission.rate_hz)
        self.encoder, self.thrust, self.loss_s = s.encoder, s.thrust, s.loss_s
        self._clock_msg, self.stale_s = s.clock_msg, s.stale_s
        if self.cfg.hover_learn.enabled:
            self.hover = HoverLearner(s.thrust.hover_thrust, self.cfg.model.g_m_s2, self.cfg.hover_learn)
        if ms.lockstep is None:
            ms.lockstep = probe_lockstep(self)
        if ms.lockstep and not ms.lockstep_rate_ok:
            self.execute(ms.fault(self.now(), f"the vehicle runs lockstep but refused QL_LOCKSTEP_HZ="
                                              f"{self.cfg.mission.rate_hz:g} (it needs 1000/N Hz: 50, 100, 200, 250, 500)"))
            return
        if ms.lockstep:
            self.say(f"lockstep: each setpoint advances the vehicle by 1/{self.cfg.mission.rate_hz:g} s; "
                     f"the companion runs on simulated time")
            switch_off_unused_streams(self.link, ms.vehicle)
        else:
            self.say(f"real time: setpoints at {self.cfg.mission.rate_hz:g} Hz on absolute deadlines")

    def check_interrupts(self) -> None:
        for name in self.intr.poll():
            self.execute(self.mission.interrupt(self.now(), name))

    def heartbeat(self) -> None:
        now = self.now()
        if now >= self._next_hb:
            self.link.send(companion_heartbeat())
            self._next_hb = now + 1.0

    def _timesync(self) -> None:
        """A TIMESYNC request now and then: the round trip for latency compensation."""
        hz = self.cfg.predict.timesync_hz
        now = self.now()
        if self.cfg.predict.enabled and hz > 0 and now >= self._next_timesync:
            self.link.send(mavlink2.MAVLink_timesync_message(0, int(now * 1e9)))
            self._next_timesync = now + 1.0 / hz

    def _check_link_preflight(self) -> None:
        hb_t = self.mission.tel.heartbeat_t
        if self.now() - hb_t > 3.0 and hb_t > -math.inf:
            self.execute(self.mission.link_lost(self.now(), "heartbeats stopped during preflight"))

    def _link_age_s(self) -> float:
        """Wall time since the last telemetry; 0 before the first (preflight's own timeout
        names what never came)."""
        if self.telemetry_wall is None:
            return 0.0
        return time.monotonic() - self.telemetry_wall

    def check_link(self) -> bool:
        age = self._link_age_s()
        if age > self.loss_s:
            self.execute(self.mission.link_lost(
                self.now(), f"link lost: no telemetry from the vehicle for {age:.2f} s "
                            f"(> offboard-loss timeout {self.loss_s:g} s); stopped streaming, asked "
                            f"for hold and land"))
            return False
        return True

    def _run_realtime(self) -> None:
        ms, link = self.mission, self.link
        period = 1.0 / self.cfg.mission.rate_hz
        sched = Scheduler(period, self.now() + period)
        self.sched = sched
        # The bundled vehicle gets neutral setpoints in every phase: if it runs lockstep after
        # all (--no-lockstep), they keep its clock running at our rate, i.e. in real time.
        always = ms.param("QL_LOCKSTEP_HZ") is not None
        self.spin = tuner = SpinTuner()
        with fine_timer_slack():
            while not ms.done:
                wait_until(sched.deadline, self.now, link.wait, self.drain, tuner=tuner)
                if self._realtime_tick(sched, always):
                    break

    def _realtime_tick(self, sched: Scheduler, always: bool) -> bool:
        """One tick on its deadline; true when the flight is over."""
        ms = self.mission
        now = self.now()
        late = sched.tick(now)
        self.check_interrupts()
        if not self.check_link():
            return True
        self.heartbeat()
        self._timesync()
        self.execute(ms.tick(now))
        if ms.done:
            return True
        self.control_tick(now, late, send_always=always)
        self.status(now)
        return False

    def idle_setpoint(self):
        """What is sent when no setpoint is due but a lockstep vehicle's clock must run."""
        if self._clock_msg is not None:
            return self._clock_msg
        tel = self.mission.tel
        return self.encoder.neutral(tel.yaw_nwu() if tel.attitude is not None else 0.0)

    def control_tick(self, now: float, late: float, send_always: bool):
        """Build State, run the controller, send the setpoint. Returns the message sent."""
        ms, tel, enc = self.mission, self.mission.tel, self.encoder
        mode = ms.setpoints
        self.monitor.update(ms.phase, tel, now)
        if mode is SetpointMode.HOLD_POSITION:
            self.link.send(ms.hold_msg)
            ms.setpoint_sent(now)
            return ms.hold_msg
        if mode is SetpointMode.NONE:
            if not send_always:
                return None
            msg = self.idle_setpoint()
            self.link.send(msg)
            return msg
        if mode is SetpointMode.NEUTRAL or self.ref is None:
            msg = enc.neutral(tel.yaw_nwu() if tel.attitude is not None else 0.0)
            self.link.send(msg)
            ms.setpoint_sent(now)
            return msg
        # TRACK
        # In lockstep the loop waited for this step's telemetry: it is never old.
        age = 0.0 if self.lockstep else now - min(tel.attitude_t, tel.position_t)
        stale = age > self.stale_s
        held = False
        cmd = None
        # the reference at the estimate's instant: what a logged row (and the trim) compares
        ref_now = self.ref.sample(now)
        age_est = max(0.0, min(estimate_age(self, now), now - self.ref.t0))
        ref = self.ref.sample(now - age_est) if age_est > 0.0 else ref_now
        self._ref_age = age_est
        state = None
        if stale:
            self.stale_ticks += 1
        else:
            state = self.state_builder.build(tel.attitude, tel.position)
            self._vel_est = state.vel_w_m_s  # the autopilot's own, logged beside the blend's
            if self.vblend is not None:
                vel = self.vblend.update(tel.position.time_boot_ms / 1000.0, state.pos_w_m, state.vel_w_m_s)
                state = State(state.pos_w_m, vel, state.euler_rad, state.euler_rate_rad_s)
            if self.cfg.guard is not None and not self._diverged:
                why = self.cfg.guard(state.pos_w_m, now)
                if why:
                    self._diverged = True
                    self.execute(ms.fault(now, why))
            state_c, lead = predicted_state(self, state, now)
            ref_law = self.ref.sample(now + lead) if lead > 0.0 else ref_now
            dt = 1.0 / self.cfg.mission.rate_hz if (self.lockstep or self.last_update_t is None) else now - self.last_update_t
            ref_law = ref_law if self.trim is None else self.trim.apply(ref_law)
            try:
                cmd = self.ctrl.update(state_c, ref_law, dt)
                self.last_update_t = now
            except NonFiniteInput as e:
                cmd = None
                self.say(f"controller refused a non-finite input: {e}", "warn")
        sent = None
        if cmd is not None:
            try:
                # an attitude setpoint carries the desired attitude's rate (setpoints.py)
                rate_d = desired_euler_rates(self.ctrl, ref_law) if enc.wants_attitude_rate else None
                sent = enc.encode(cmd, state_c.euler_rad, rate_d, ref_now)
            except NonFiniteSetpoint as e:
                self.nonfinite_total += 1
                if self.nonfinite_run == 0:
                    self.say(f"{e}: holding the last safe setpoint", "warn")
                self.nonfinite_run += 1
                held = True
        if sent is not None and self.hover is not None and enc.level != "position":
            learn_hover(self.hover, self.encoder, self.cfg.model, now, cmd, state)
        if sent is not None and self.trim is not None and not self.ref.frozen:
            self.trim.update(tel.position.time_boot_ms / 1000.0, state.pos_w_m, ref, cmd.diag.saturated)
        if sent is not None:
            self.nonfinite_run = 0
            self.last_safe = sent
            self.last_cmd = cmd
        elif self.last_safe is None:
            sent = (enc.neutral(tel.yaw_nwu()), (math.nan,) * 5)
            self.last_safe = sent
        msg, values = sent if sent is not None else self.last_safe
        self.link.send(msg)
        ms.setpoint_sent(now)
        if self.nonfinite_run > max(5, int(0.1 * self.cfg.mission.rate_hz)):
            self.nonfinite_run = 0
            self.execute(ms.fault(now, "the controller kept producing non-finite commands: aborting to hold and land"))
        if state is not None and cmd is not None and not self.ref.frozen:
            self._log(now, state, ref, cmd, values, age, late, stale, held)
            if self.last_err > self.cfg.mission.max_error_m and not self._diverged:
                self._diverged = True
                self.execute(ms.fault(now, f"diverging: tracking error {self.last_err:.2f} m exceeds "
                                           f"--max-error {self.cfg.mission.max_error_m:g} m: aborting to hold and land"))
        self.last_state = state or self.last_state
        return msg

    def _log(self, now, st: State, ref: Reference, cmd: Command, values, age, late, stale, held):
        tau = self.ref.tau(now)
        p, rp = st.pos_w_m, ref.pos_w_m
        e = (p[0] - rp[0], p[1] - rp[1], p[2] - rp[2])
        err = math.sqrt(e[0] ** 2 + e[1] ** 2 + e[2] ** 2)
        d = cmd.diag
        t_pos = self.mission.tel.position.time_boot_ms / 1000.0
        self.truth.log((tau, *p, *st.vel_w_m_s, *st.euler_rad, *st.euler_rate_rad_s,
                        *rp, ref.yaw_rad, err, cmd.thrust_n, *cmd.moment_b_nm,
                        *cmd.att_d_euler_rad, *cmd.rate_d_b_rad_s,
                        *(d.c1_hat or NAN6), *(d.rho or NAN6), 1.0 if d.saturated else 0.0,
                        *(d.bias or NAN6),
                        now, self.mission.tel.attitude.time_boot_ms / 1000.0, *ref.vel_w_m_s, *e, *(d.sliding or NAN6),
                        *values, age, late, 1.0 if stale else 0.0, 1.0 if held else 0.0,
                        *(self.trim.delta if self.trim is not None else (0.0, 0.0, 0.0)),
                        *self._vel_est, t_pos, self._ref_age),
                       t_pos, p)
        self.last_err = err

    def status(self, now: float) -> None:
        report.status(self, now)

    def _result(self) -> FlightResult:
        return report.flight_result(self)


def fly(cfg: FlyConfig) -> FlightResult:
    """Connect, fly, hand back: the function `quadlink fly` and the tests call."""
    return Flight(cfg).run()
