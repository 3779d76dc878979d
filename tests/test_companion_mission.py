"""The companion's mission state machine, paired in memory with a fake PX4, on a fake clock.

No sockets and no sleeping: the mission is fed decoded messages and `now` (the h11 pattern),
so every timeout is exercised in microseconds, and messages can be dropped on purpose.
"""
from __future__ import annotations

import math
import random

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from quadlink.companion.mission import (EXIT_CODES, PX4, TRANSITIONS, Finished, IllegalTransition, Mission,
                              MissionConfig, Notice, Outcome, Phase, Send, SetpointMode,
                              StartTrajectory, StopTrajectory, Target)

PX4_OFFBOARD = 6 << 16
PX4_LOITER = (4 << 16) | (3 << 24)
PX4_TAKEOFF = (4 << 16) | (2 << 24)
PX4_LAND = (4 << 16) | (6 << 24)


class FakePX4:
    """Just enough of PX4's offboard behaviour: params, arm, takeoff (climbs at 1 m/s to
    MIS_TAKEOFF_ALT, then loiters), mode changes (offboard only with setpoints streaming in
    the last 0.5 s), land (0.5 m/s) and auto-disarm on the ground. Telemetry at 50 Hz."""

    def __init__(self, *, params=None, refuse_arm=False, refuse_offboard=None, silent=False,
                 deaf_to_setpoints=False):
        self.deaf_to_setpoints = deaf_to_setpoints
        self.params = {"MPC_THR_HOVER": 0.25, "COM_OF_LOSS_T": 0.5, "MIS_TAKEOFF_ALT": 2.5,
                       "QL_LOCKSTEP": 0.0} if params is None else dict(params)
        self.codec = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.armed = False
        self.mode = PX4_LOITER
        self.alt = 0.0
        self.vz = 0.0
        self.target_alt = None
        self.refuse_arm = refuse_arm
        self.refuse_offboard = refuse_offboard
        self.last_setpoint_t = -math.inf
        self.setpoints = 0
        self.silent = silent  # dead: answers nothing, sends nothing
        self.t_last = None
        self.next_tel = 0.0
        self.next_hb = 0.0
        self.ground_since = None
        self.auto_disarm_s = 0.5  # on the ground this long: disarms by itself
        self.commands = []

    def _ack(self, cmd, result):
        return mavlink2.MAVLink_command_ack_message(cmd, result, 0, 0, 245, 191)

    def _text(self, s):
        return mavlink2.MAVLink_statustext_message(mavlink2.MAV_SEVERITY_CRITICAL, s.encode())

    def handle(self, msg, now):
        if self.silent:
            return []
        kind = msg.get_type()
        out = []
        if kind == "PARAM_REQUEST_READ":
            name = msg.param_id
            if name in self.params:
                out.append(mavlink2.MAVLink_param_value_message(name.encode(), self.params[name], 9, len(self.params), 0))
        elif kind == "PARAM_SET":
            self.params[msg.param_id] = msg.param_value
            out.append(mavlink2.MAVLink_param_value_message(msg.param_id.encode(), msg.param_value, 9, len(self.params), 0))
        elif kind in ("SET_ATTITUDE_TARGET", "SET_ACTUATOR_CONTROL_TARGET"):
            if self.deaf_to_setpoints:
                return out
            self.last_setpoint_t = now
            self.setpoints += 1
        elif kind == "COMMAND_LONG":
            c = msg.command
            self.commands.append((now, c))
            if c == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
                if msg.param1 == 1.0 and self.refuse_arm:
                    out += [self._text("Arming denied: preflight check failed"), self._ack(c, mavlink2.MAV_RESULT_DENIED)]
                else:
                    self.armed = msg.param1 == 1.0
                    out.append(self._ack(c, 0))
            elif c == mavlink2.MAV_CMD_NAV_TAKEOFF:
                if not self.armed:
                    out.append(self._ack(c, mavlink2.MAV_RESULT_DENIED))
                else:
                    self.mode = PX4_TAKEOFF
                    self.target_alt = self.params["MIS_TAKEOFF_ALT"]
                    out.append(self._ack(c, 0))
            elif c == mavlink2.MAV_CMD_DO_SET_MODE:
                main, sub = int(msg.param2), int(msg.param3)
                if main == 6:
                    if self.refuse_offboard:
                        out += [self._text(self.refuse_offboard), self._ack(c, mavlink2.MAV_RESULT_DENIED)]
                    elif now - self.last_setpoint_t > 0.5:
                        out += [self._text("Switching to Offboard is currently not available"),
                                self._ack(c, mavlink2.MAV_RESULT_TEMPORARILY_REJECTED)]
                    else:
                        self.mode = PX4_OFFBOARD
                        out.append(self._ack(c, 0))
                else:
                    self.mode = (main << 16) | (sub << 24)
                    out.append(self._ack(c, 0))
            elif c == mavlink2.MAV_CMD_NAV_LAND:
                self.mode = PX4_LAND
                out.append(self._ack(c, 0))
            elif c == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
                out.append(self._ack(c, 0))
            else:
                out.append(self._ack(c, mavlink2.MAV_RESULT_UNSUPPORTED))
        return out

    def tick(self, now):
        if self.silent:
            return []
        dt = 0.0 if self.t_last is None else now - self.t_last
        self.t_last = now
        if self.mode == PX4_TAKEOFF:
            self.vz = 1.0
            if self.alt >= self.target_alt:
                self.mode, self.vz = PX4_LOITER, 0.0
        elif self.mode == PX4_LAND:
            self.vz = -0.5
        elif self.mode == PX4_OFFBOARD:
            self.vz = 0.0
            if now - self.last_setpoint_t > self.params["COM_OF_LOSS_T"]:
                self.mode = PX4_LOITER  # offboard-loss failsafe
        else:
            self.vz = 0.0
        self.alt = max(0.0, self.alt + self.vz * dt)
        if self.alt <= 0.0 and self.mode == PX4_LAND:
            self.vz = 0.0
            self.ground_since = self.ground_since if self.ground_since is not None else now
            if now - self.ground_since > self.auto_disarm_s:
                self.armed = False
        out = []
        if now >= self.next_hb:
            self.next_hb = now + 1.0
            base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
            out.append(mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4,
                                                          base, self.mode, mavlink2.MAV_STATE_ACTIVE if self.armed else mavlink2.MAV_STATE_STANDBY, 3))
        if now >= self.next_tel:
            self.next_tel = now + 0.02
            ms = int(now * 1000)
            out.append(mavlink2.MAVLink_attitude_message(ms, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0))
            out.append(mavlink2.MAVLink_local_position_ned_message(ms, 0.5, -0.25, -self.alt, 0.0, 0.0, -self.vz))
            landed = (mavlink2.MAV_LANDED_STATE_ON_GROUND if self.alt <= 0.0
                      else mavlink2.MAV_LANDED_STATE_IN_AIR)
            out.append(mavlink2.MAVLink_extended_sys_state_message(0, landed))
        return out


class Pair:
    """Mission <-> FakePX4 through real MAVLink 2 packing and parsing, on a fake clock."""

    def __init__(self, mission: Mission, px4: FakePX4, *, loss=0.0, seed=1, dt=0.01, stream=True):
        self.m, self.v = mission, px4
        self.now = 0.0
        self.dt = dt
        self.rng = random.Random(seed)
        self.loss = loss
        self.companion = mavlink2.MAVLink(None, srcSystem=245, srcComponent=191)
        self.rx_companion = mavlink2.MAVLink(None)
        self.rx_vehicle = mavlink2.MAVLink(None)
        self.actions = []
        self.stream = stream
        self.sent = []

    def _to_vehicle(self, msg):
        self.sent.append((self.now, msg.get_type()))
        buf = msg.pack(self.companion)
        if self.rng.random() < self.loss:
            return
        for m in self.rx_vehicle.parse_buffer(buf) or []:
            for reply in self.v.handle(m, self.now):
                self._to_companion(reply)

    def _to_companion(self, msg):
        buf = msg.pack(self.v.codec)
        if self.rng.random() < self.loss:
            return
        for m in self.rx_companion.parse_buffer(buf) or []:
            self._do(self.m.handle(m, self.now))

    def _do(self, actions):
        for a in actions:
            self.actions.append((self.now, a))
            if isinstance(a, Send):
                self._to_vehicle(a.msg)

    def step(self):
        self.now = round(self.now + self.dt, 9)
        for msg in self.v.tick(self.now):
            self._to_companion(msg)
        self._do(self.m.tick(self.now))
        if self.stream and self.m.setpoints is not SetpointMode.NONE and not self.m.done:
            sp = mavlink2.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, 0.25)
            self._to_vehicle(sp)
            self.m.setpoint_sent(self.now)

    def run(self, until_s=200.0, stop=None):
        while not self.m.done and self.now < until_s:
            self.step()
            if stop is not None and stop(self):
                return
        return self.finished()

    def finished(self):
        fins = [a for _, a in self.actions if isinstance(a, Finished)]
        return fins[-1] if fins else None

    def phases(self):
        return [h[3] for h in self.m.history]

    def notices(self):
        return [a.text for _, a in self.actions if isinstance(a, Notice)]


def mission(**kw):
    cfg = dict(takeoff_alt_m=2.0, duration_s=5.0, hold_s=1.0, rate_hz=100.0)
    cfg.update(kw)
    return Mission(PX4, MissionConfig(**cfg), Target(1, 1))


def test_nominal_flight_goes_through_every_phase_in_order():
    p = Pair(mission(), FakePX4())
    fin = p.run()
    assert fin is not None and fin.outcome is Outcome.COMPLETED, p.notices()
    assert p.phases() == [Phase.ARMING, Phase.TAKEOFF, Phase.PRIMING, Phase.OFFBOARD_REQUEST,
                          Phase.TRACKING, Phase.HOLD_REQUEST, Phase.HOLDING, Phase.LANDING,
                          Phase.DISARMING, Phase.DONE]
    assert not p.v.armed and p.v.alt == 0.0
    # the trajectory starts at the vehicle's position and heading when offboard begins
    starts = [a for _, a in p.actions if isinstance(a, StartTrajectory)]
    assert len(starts) == 1
    s = starts[0]
    assert s.origin_w_m == pytest.approx((0.5, 0.25, 2.0), abs=0.05)  # NED (0.5, -0.25) -> NWU
    assert s.yaw0_rad == pytest.approx(-0.3)
    # it is flown for duration_s of mission time, then frozen
    t_start = next(t for t, a in p.actions if isinstance(a, StartTrajectory))
    t_stop = next(t for t, a in p.actions if isinstance(a, StopTrajectory))
    assert t_stop - t_start == pytest.approx(5.0, abs=0.02)


def test_setpoints_stream_before_offboard_is_requested():
    p = Pair(mission(), FakePX4())
    p.run()
    t_req = next(t for t, c in p.v.commands if c == mavlink2.MAV_CMD_DO_SET_MODE)
    before = [t for t, kind in p.sent if kind == "SET_ATTITUDE_TARGET" and t < t_req]
    assert len(before) >= 10 and t_req - before[0] >= 0.5 - 1e-9


def test_parameters_read_and_sources_named():
    p = Pair(mission(), FakePX4(params={"MPC_THR_HOVER": 0.31}))
    p.run(until_s=3.0, stop=lambda p: p.m.phase is not Phase.PREFLIGHT)
    assert p.m.params["MPC_THR_HOVER"].value == pytest.approx(0.31)
    assert p.m.params["MPC_THR_HOVER"].source == "autopilot"
    assert p.m.params["COM_OF_LOSS_T"].source == "config"
    assert any("COM_OF_LOSS_T not served" in n for n in p.notices())
    assert not p.m.lockstep


def test_lockstep_vehicle_is_asked_for_the_companion_rate():
    v = FakePX4(params={"MPC_THR_HOVER": 0.25, "COM_OF_LOSS_T": 1.0, "QL_LOCKSTEP": 1.0,
                        "QL_LOCKSTEP_HZ": 250.0, "MIS_TAKEOFF_ALT": 2.5})
    p = Pair(mission(rate_hz=200.0), v)
    p.run(until_s=3.0, stop=lambda p: p.m.phase is not Phase.PREFLIGHT)
    assert p.m.lockstep is True and p.m.lockstep_rate_ok and v.params["QL_LOCKSTEP_HZ"] == 200.0
    assert p.m.history[0][2] == "ready_on_ground"


def test_vehicle_with_a_lockstep_rate_but_no_lockstep_flag_is_left_to_the_probe():
    v = FakePX4(params={"MPC_THR_HOVER": 0.25, "COM_OF_LOSS_T": 1.0, "QL_LOCKSTEP_HZ": 250.0,
                        "MIS_TAKEOFF_ALT": 2.5})
    p = Pair(mission(rate_hz=100.0), v)
    p.run(until_s=3.0, stop=lambda p: p.m.phase is not Phase.PREFLIGHT)
    assert p.m.lockstep is None and p.m.lockstep_rate_ok and v.params["QL_LOCKSTEP_HZ"] == 100.0


class RefusingRates(FakePX4):
    def handle(self, msg, now):
        if msg.get_type() == "PARAM_SET" and msg.param_id == "QL_LOCKSTEP_HZ" and msg.param_value not in (100.0, 250.0):
            return [mavlink2.MAVLink_param_value_message(b"QL_LOCKSTEP_HZ", self.params["QL_LOCKSTEP_HZ"], 9, 1, 0)]
        return super().handle(msg, now)


def test_lockstep_vehicle_refusing_the_rate_fails_preflight_with_the_reason():
    v = RefusingRates(params={"MPC_THR_HOVER": 0.25, "COM_OF_LOSS_T": 1.0, "QL_LOCKSTEP": 1.0,
                              "QL_LOCKSTEP_HZ": 250.0, "MIS_TAKEOFF_ALT": 2.5})
    p = Pair(mission(rate_hz=300.0), v)
    fin = p.run()
    assert fin.outcome is Outcome.ABORTED and "1000/N" in fin.reason and not v.armed


def test_arming_refused_reports_the_autopilots_reason():
    p = Pair(mission(), FakePX4(refuse_arm=True))
    fin = p.run()
    assert fin.outcome is Outcome.REFUSED and fin.outcome.exit_code == 5
    assert "preflight check failed" in fin.reason and "DENIED" in fin.reason


def test_offboard_refused_lands_and_reports_reason():
    p = Pair(mission(), FakePX4(refuse_offboard="Offboard denied: no position estimate"))
    fin = p.run()
    assert fin.outcome is Outcome.REFUSED
    assert "no position estimate" in fin.reason
    assert Phase.TRACKING not in p.phases()
    # the fake disarms itself 0.5 s on the ground, before ON_GROUND has been held 1 s: its own
    # disarm ends the flight
    assert p.phases()[-3:] == [Phase.HOLDING, Phase.LANDING, Phase.DONE]
    assert p.m.history[-1][2] == "disarmed"
    assert not p.v.armed and p.v.alt == 0.0


def test_offboard_without_setpoints_is_refused_by_px4():
    """The protocol contract: no setpoint stream, no offboard (and we say what PX4 said)."""
    p = Pair(mission(), FakePX4(deaf_to_setpoints=True))
    fin = p.run()
    assert fin.outcome is Outcome.REFUSED
    assert "not available" in fin.reason and "TEMPORARILY_REJECTED" in fin.reason


@pytest.mark.parametrize("phase", [Phase.PREFLIGHT, Phase.TAKEOFF, Phase.PRIMING,
                                   Phase.TRACKING, Phase.HOLDING, Phase.LANDING])
def test_interrupt_in_any_phase_holds_lands_and_says_so(phase):
    p = Pair(mission(), FakePX4())
    p.run(stop=lambda p: p.m.phase is phase and p.now - p.m.phase_t > 0.3)
    assert p.m.phase is phase
    p._do(p.m.interrupt(p.now))
    fin = p.run()
    assert fin.outcome is Outcome.INTERRUPTED and fin.outcome.exit_code == 130
    assert not p.v.armed and p.v.alt == 0.0
    if phase is not Phase.PREFLIGHT:
        assert Phase.LANDING in p.phases()
    if phase is Phase.TRACKING:
        assert any(isinstance(a, StopTrajectory) for _, a in p.actions)
        assert Phase.HOLDING in p.phases()


def test_second_interrupt_leaves_at_once():
    p = Pair(mission(), FakePX4())
    p.run(stop=lambda p: p.m.phase is Phase.TRACKING)
    p._do(p.m.interrupt(p.now))
    p.step()
    p._do(p.m.interrupt(p.now))
    assert p.m.done and p.finished().outcome is Outcome.INTERRUPTED_UNCONFIRMED


def test_link_lost_stops_streaming_and_asks_for_hold_and_land():
    p = Pair(mission(), FakePX4())
    p.run(stop=lambda p: p.m.phase is Phase.TRACKING and p.now - p.m.phase_t > 1.0)
    acts = p.m.link_lost(p.now, "no telemetry for 0.6 s")
    sent = [a.msg for a in acts if isinstance(a, Send)]
    assert [m.command for m in sent] == [mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_CMD_NAV_LAND]
    assert p.m.done and p.m.outcome is Outcome.LINK_LOST and p.m.outcome.exit_code == 4
    assert p.m.setpoints is SetpointMode.NONE


def test_autopilot_leaving_offboard_is_a_takeover():
    v = FakePX4()
    p = Pair(mission(), v)
    p.run(stop=lambda p: p.m.phase is Phase.TRACKING and p.now - p.m.phase_t > 1.0)
    p.stream = False  # the companion stalls: the fake PX4's offboard-loss failsafe fires
    fin = p.run()
    assert fin.outcome is Outcome.TOOK_OVER and "AUTO.LOITER" in fin.reason


class StaleHeartbeatPX4(FakePX4):
    """PX4 as measured on SIH: right after the accepted switch to offboard, one heartbeat on
    the wire still names the old mode (composed before the switch). With `falls_back`, the
    vehicle really does return to LOITER at once and stays there."""

    def __init__(self, *, falls_back=False, **kw):
        super().__init__(**kw)
        self.falls_back = falls_back

    def handle(self, msg, now):
        old = self.mode
        out = super().handle(msg, now)
        if self.mode == PX4_OFFBOARD and old != PX4_OFFBOARD:
            base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
            out.append(mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4,
                                                          base, old, mavlink2.MAV_STATE_ACTIVE, 3))
            if self.falls_back:
                self.mode = old
        return out


def test_a_stale_heartbeat_just_after_the_switch_is_not_a_takeover():
    p = Pair(mission(), StaleHeartbeatPX4())
    fin = p.run()
    assert fin.outcome is Outcome.COMPLETED, fin.reason
    assert any("still says AUTO.LOITER: the next one decides" in n for n in p.notices()), p.notices()


def test_an_autopilot_that_really_falls_back_at_once_is_still_a_takeover():
    p = Pair(mission(), StaleHeartbeatPX4(falls_back=True))
    fin = p.run()
    assert fin.outcome is Outcome.TOOK_OVER and "AUTO.LOITER" in fin.reason
    tracking = next(t for t, _, _, nxt in p.m.history if nxt is Phase.TRACKING)
    assert p.now - tracking <= 1.1  # decided by the next heartbeat (1 Hz), not later


def test_priming_times_out_if_the_loop_never_streams():
    p = Pair(mission(), FakePX4(), stream=False)
    fin = p.run()
    assert fin.outcome is Outcome.ABORTED and "no setpoints were streamed" in fin.reason
    assert Phase.OFFBOARD_REQUEST not in p.phases() and not p.v.armed


def test_preflight_times_out_naming_what_is_missing():
    p = Pair(mission(preflight_timeout_s=2.0), FakePX4(silent=True))
    fin = p.run()
    assert fin.outcome is Outcome.ABORTED
    assert "no heartbeat" in fin.reason and "LOCAL_POSITION_NED" in fin.reason
    assert p.now == pytest.approx(2.0, abs=0.05)


def test_takeoff_timeout_aborts_to_land():
    v = FakePX4()
    p = Pair(mission(takeoff_timeout_s=1.0, takeoff_alt_m=2.0), v)
    v.params["MIS_TAKEOFF_ALT"] = 2.0
    # The fake climbs at 1 m/s: 1 s is not enough for 1.8 m.
    fin = p.run()
    assert fin.outcome is Outcome.ABORTED and "takeoff did not reach" in fin.reason
    assert Phase.LANDING in p.phases() and not v.armed


def test_commands_are_retried_through_packet_loss():
    p = Pair(mission(command_attempts=10, param_attempts=10), FakePX4(), loss=0.3, seed=7)
    fin = p.run()
    assert fin.outcome is Outcome.COMPLETED, p.notices()


def test_already_flying_skips_arm_and_takeoff():
    v = FakePX4()
    v.armed, v.alt = True, 3.0
    p = Pair(mission(), v)
    fin = p.run()
    assert fin.outcome is Outcome.COMPLETED
    assert p.phases()[0] is Phase.PRIMING


def test_illegal_transition_is_a_named_error():
    m = mission()
    with pytest.raises(IllegalTransition, match="'landed' is not allowed in phase 'preflight'"):
        m._go(0.0, "landed")


def test_transition_table_reaches_done_from_every_phase():
    for ph in Phase:
        if ph is Phase.DONE:
            continue
        assert TRANSITIONS[(ph, "link_lost")] is Phase.DONE
        assert (ph, "abort") in TRANSITIONS


def test_exit_codes_are_distinct_and_documented():
    codes = [o.exit_code for o in Outcome]
    assert len(codes) == len(set(codes))
    assert set(EXIT_CODES) >= {0, 1, 2, 3, 4, 5, 130}


def test_preflight_waits_for_the_loop_to_be_set_up_when_asked():
    p = Pair(mission(wait_for_loop=True), FakePX4())
    p.run(until_s=3.0)
    assert p.m.phase is Phase.PREFLIGHT and p.m.params_done and not p.v.armed
    p._do(p.m.loop_ready(p.now))
    assert p.m.history[0][2] == "ready_on_ground" and p.v.armed


def test_chunked_statustext_is_reassembled():
    from quadlink.companion.mission import Telemetry
    tel = Telemetry(Target(1, 1))
    codec, rx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1), mavlink2.MAVLink(None)
    text = "Switching to OFFBOARD denied: no setpoints (stream one at > 2 Hz first)"
    chunks = [text[i:i + 50].encode() for i in range(0, len(text), 50)]
    done = []
    for seq, c in enumerate(chunks):
        msg = rx.parse_buffer(mavlink2.MAVLink_statustext_message(2, c, 9, seq).pack(codec))[0]
        done.append(tel.update(msg, 0.0))
    assert done == [False, True] and tel.statustexts[-1][2] == text
