"""The companion's ArduPilot profile, sans-I/O: the mission paired in memory with the bundled
vehicle's ArduCopter personality (SimVehicle: autopilot, inner loops and physics, no network),
through real MAVLink 2 packing and parsing, on simulated time.

What it shows: GUIDED before arming, NAV_TAKEOFF with the altitude above home, no attitude
setpoint during GUIDED's takeoff, the hold in GUIDED (a position target where the vehicle is,
never LOITER: with no pilot it descends), LAND and ArduCopter's own disarm; the thrust
check (GUID_OPTIONS bit 3) stopping the flight with the exact message, or - when allowed -
writing the bit and reading it back before anything is armed; the angle-boost compensation.
"""
from __future__ import annotations

import dataclasses
import math

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from quadlink.companion.mission import (ARDUPILOT, PX4, Finished, Mission, MissionConfig, Notice, Outcome,
                              Phase, Send, SetpointMode, Target, UnsupportedAutopilot, profile_for)
from quadlink.companion.offboard import SetpointEncoder, ThrustScale
from sim_bridge.server import SimVehicle
from sim_bridge.vehicle_config import load_sim_config

EXACT = ("ArduPilot treats SET_ATTITUDE_TARGET thrust as a climb rate: set GUID_OPTIONS bit 3 "
         "(value 8), e.g. param set GUID_OPTIONS 8, or rerun with --allow-param-write")


def vehicle(battery_mah: float | None = None, **ardupilot) -> SimVehicle:
    cfg = load_sim_config().with_autopilot("ardupilot")
    if ardupilot:
        cfg = dataclasses.replace(cfg, ardupilot=dataclasses.replace(cfg.ardupilot, **ardupilot))
    if battery_mah is not None:
        cfg = dataclasses.replace(cfg, battery=dataclasses.replace(cfg.battery, capacity_mah=battery_mah))
    return SimVehicle(cfg)


class Pair:
    """Mission <-> SimVehicle (ArduCopter personality) at 100 Hz of simulated time. While the
    mission wants setpoints the pair streams neutral ones (level, hover thrust), as the loop
    does before its controller runs; `intercept(msg)` may answer a message instead of the
    vehicle."""

    def __init__(self, mission: Mission, veh: SimVehicle, intercept=None):
        self.m, self.v = mission, veh
        self.intercept = intercept
        self.companion = mavlink2.MAVLink(None, srcSystem=245, srcComponent=191)
        self.vehicle_codec = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.rx_vehicle, self.rx_companion = mavlink2.MAVLink(None), mavlink2.MAVLink(None)
        self.actions, self.sent = [], []
        self.hover = veh.ap.params["MOT_THST_HOVER"]
        veh.telemetry()
        self._deliver()

    @property
    def now(self) -> float:
        return self.v.now

    def _to_vehicle(self, msg) -> None:
        self.sent.append((self.now, self.m.phase, msg))
        for m in self.rx_vehicle.parse_buffer(msg.pack(self.companion)) or []:
            answer = self.intercept(m) if self.intercept else None
            if answer is not None:
                self._to_companion(answer)
            else:
                self.v.handle(m, "gcs")
        self._deliver()

    def _to_companion(self, msg) -> None:
        for m in self.rx_companion.parse_buffer(msg.pack(self.vehicle_codec)) or []:
            self._do(self.m.handle(m, self.now))

    def _deliver(self) -> None:
        for link, msg in self.v.drain():
            if link in (None, "gcs"):  # the companion is on the UDP link
                self._to_companion(msg)

    def _do(self, actions) -> None:
        for a in actions:
            self.actions.append((self.now, a))
            if isinstance(a, Send):
                self._to_vehicle(a.msg)

    def step(self) -> None:
        self.v.advance(10)
        self.v.telemetry()
        self._deliver()
        self._do(self.m.tick(self.now))
        if self.m.setpoints is SetpointMode.HOLD_POSITION and not self.m.done:
            self._to_vehicle(self.m.hold_msg)
            self.m.setpoint_sent(self.now)
        elif self.m.setpoints is not SetpointMode.NONE and not self.m.done:
            self._to_vehicle(mavlink2.MAVLink_set_attitude_target_message(
                0, 1, 1, 128, [1, 0, 0, 0], 0.0, 0.0, 0.0, self.hover))
            self.m.setpoint_sent(self.now)

    def run(self, until_s: float = 60.0):
        while not self.m.done and self.now < until_s:
            self.step()
        fins = [a for _, a in self.actions if isinstance(a, Finished)]
        return fins[-1] if fins else None

    def notices(self):
        return [a.text for _, a in self.actions if isinstance(a, Notice)]

    def commands(self):
        return [(ph, m.command, m) for _, ph, m in self.sent if m.get_type() == "COMMAND_LONG"
                and m.command not in TELEMETRY_REQUESTS]


# Asking for telemetry is not flying: streams, the version, home.
TELEMETRY_REQUESTS = (mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAV_CMD_REQUEST_MESSAGE,
                      mavlink2.MAV_CMD_GET_HOME_POSITION)


def mission(**kw) -> Mission:
    cfg = dict(takeoff_alt_m=2.0, duration_s=3.0, hold_s=1.0, rate_hz=100.0)
    cfg.update(kw)
    return Mission(ARDUPILOT, MissionConfig(**cfg), Target(1, 1))


def test_profile_is_chosen_from_the_heartbeat_and_names_copter_modes():
    assert profile_for(mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, mavlink2.MAV_TYPE_QUADROTOR) is ARDUPILOT
    assert profile_for(mavlink2.MAV_AUTOPILOT_PX4, mavlink2.MAV_TYPE_QUADROTOR) is PX4
    with pytest.raises(UnsupportedAutopilot, match="FIXED_WING is not supported: only ArduCopter"):
        profile_for(mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, mavlink2.MAV_TYPE_FIXED_WING)
    hb = mavlink2.MAVLink_heartbeat_message(2, 3, 217, 20, 4, 3)
    assert ARDUPILOT.mode_name(hb) == "GUIDED_NOGPS" and ARDUPILOT.is_offboard(hb)
    # hold: BRAKE (17) when asked for as a mode; never LOITER (5), which reads the pilot's throttle
    assert ARDUPILOT.set_offboard(Target()).param2 == 4 and ARDUPILOT.set_hold(Target()).param2 == 17
    assert ARDUPILOT.hold_by_position_target and not PX4.hold_by_position_target
    assert ARDUPILOT.takeoff(Target(), 2.5).param7 == 2.5  # above home, not AMSL


@pytest.mark.parametrize("options, wanted", [(0, 8), (1, 9), (3, 11)])
def test_thrust_fix_names_the_parameter_and_the_value_to_set(options, wanted):
    fix = ARDUPILOT.thrust_fix({"GUID_OPTIONS": float(options)})
    assert (fix.name, fix.current, fix.wanted) == ("GUID_OPTIONS", options, wanted)
    assert fix.message == EXACT.replace("GUID_OPTIONS 8", f"GUID_OPTIONS {wanted}")
    assert ARDUPILOT.thrust_fix({"GUID_OPTIONS": 8.0}) is None
    assert ARDUPILOT.thrust_fix({"GUID_OPTIONS": 13.0}) is None
    assert ARDUPILOT.thrust_fix({}).wanted is None  # not served: nothing to write
    assert PX4.thrust_fix({}) is None


def test_thrust_not_set_stops_before_arming_with_the_exact_message():
    v = vehicle()
    p = Pair(mission(), v)
    fin = p.run()
    assert fin.outcome is Outcome.NOT_CONFIGURED and fin.outcome.exit_code == 2
    assert fin.reason == EXACT
    assert not v.ap.armed and v.ap.params["GUID_OPTIONS"] == 0.0
    assert p.commands() == []  # no mode change, no arming: nothing was flown
    assert not any(m.get_type() == "PARAM_SET" and m.param_id == "GUID_OPTIONS" for _, _, m in p.sent)


def test_allowed_param_write_sets_reads_back_then_flies_guided_takeoff_hold_land():
    v = vehicle()
    p = Pair(mission(allow_param_write=True), v)
    fin = p.run()
    assert fin.outcome is Outcome.COMPLETED, p.notices()
    assert v.ap.params["GUID_OPTIONS"] == 8.0
    # written, then read back, both before anything was armed
    writes = [(t, m) for t, ph, m in p.sent if m.get_type() == "PARAM_SET" and m.param_id == "GUID_OPTIONS"]
    reads = [(t, m) for t, ph, m in p.sent if m.get_type() == "PARAM_REQUEST_READ" and m.param_id == "GUID_OPTIONS"]
    assert writes and writes[0][1].param_value == 8.0 and reads[-1][0] >= writes[0][0]
    arm_t = next(t for t, ph, m in p.sent if m.get_type() == "COMMAND_LONG" and m.command == 400)
    assert reads[-1][0] <= arm_t
    assert any("GUID_OPTIONS set to 8 (was 0) and read back" in n for n in p.notices())
    # ArduCopter's order: GUIDED, arm, NAV_TAKEOFF (param7 above home), hold in GUIDED, NAV_LAND
    cmds = [(c, m.param2 if c == 176 else (m.param7 if c == 22 else m.param1)) for _, c, m in p.commands()]
    assert cmds[:3] == [(176, 4.0), (400, 1.0), (22, 2.0)]
    assert {c for c in cmds if c[0] == 176} == {(176, 4.0)}  # GUIDED only: no LOITER, no other mode
    held = [m for t, ph, m in p.sent if ph is Phase.HOLDING and m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert len(held) > 10 and len({(m.x, m.y, m.z) for m in held}) == 1  # one point, streamed
    # no setpoint reached the autopilot during GUIDED's takeoff (it would have ended it)
    assert not [m for t, ph, m in p.sent if ph is Phase.TAKEOFF and m.get_type() == "SET_ATTITUDE_TARGET"]
    # landed in LAND (which disarms on touchdown by itself; the mission's disarm may come first)
    assert not v.ap.armed and v.ap.mode_name == "LAND" and v.physics.crash is None
    phases = [h[3] for h in p.m.history]
    assert phases[-1] is Phase.DONE and Phase.LANDING in phases
    assert Phase.PRIMING in [h[3] for h in p.m.history]  # passed through at once (no stream needed)
    assert v.ap.stats.setpoints_accepted > 250  # the tracking setpoints, in GUIDED


def test_a_refused_param_write_is_a_refusal_with_the_reason_and_nothing_armed():
    v = vehicle()

    def stubborn(msg):  # an autopilot that keeps its value (e.g. a locked parameter)
        if msg.get_type() == "PARAM_SET" and msg.param_id == "GUID_OPTIONS":
            return mavlink2.MAVLink_param_value_message(b"GUID_OPTIONS", 0.0, 9, 1, 0)
        return None

    p = Pair(mission(allow_param_write=True), v, intercept=stubborn)
    fin = p.run()
    assert fin.outcome is Outcome.REFUSED and fin.outcome.exit_code == 5
    assert fin.reason.startswith("GUID_OPTIONS=8 was not accepted (it reports 0): set it on the "
                                 "autopilot (param set GUID_OPTIONS 8)"), fin.reason
    assert not v.ap.armed and p.commands() == []


def test_arming_refused_reports_the_autopilots_prearm_text():
    v = vehicle(battery_mah=0.1, guid_options=8)  # a battery that the idle current empties
    v.advance(4000)
    v.drain()
    p = Pair(mission(preflight_timeout_s=12.0), v)  # refused, asked again every 5 s, then given up
    fin = p.run()
    assert fin.outcome is Outcome.REFUSED and fin.outcome.exit_code == 5
    assert sum(n.startswith("arming refused (") for n in p.notices()) == 2 and 10.0 <= p.now - p.m.t0 <= 12.0
    assert fin.reason.startswith("arming refused: MAV_CMD_COMPONENT_ARM_DISARM FAILED: PreArm: Battery 1 "
                                 "below minimum arming capacity (0 %)"), fin.reason
    assert not v.ap.armed and v.ap.mode_name == "GUIDED"  # GUIDED was accepted first


def test_rate_setpoints_are_encoded_with_the_angle_boost_cancelled():
    from controllers.types import Command
    scale = ThrustScale(20.0, 0.25)
    plain = SetpointEncoder("rates", Target(), scale)
    boosted = SetpointEncoder("rates", Target(), scale, cancel_angle_boost=True)
    cmd = Command(thrust_n=5.0, moment_b_nm=(0.0, 0.0, 0.0), att_d_euler_rad=(0.3, 0.0, 0.0),
                  rate_d_b_rad_s=(0.1, 0.0, 0.0))
    tilt = (math.radians(20.0), math.radians(10.0), 1.0)
    assert plain.encode(cmd, tilt)[0].thrust == pytest.approx(0.25)
    assert boosted.encode(cmd, tilt)[0].thrust == pytest.approx(
        0.25 * math.cos(tilt[0]) * math.cos(tilt[1]))  # the vehicle's tilt under rate setpoints
    att = SetpointEncoder("attitude", Target(), scale, cancel_angle_boost=True)
    assert att.encode(cmd, tilt)[0].thrust == pytest.approx(0.25 * math.cos(0.3))  # the commanded tilt


@pytest.mark.parametrize("profile, own, foreign", [
    (ARDUPILOT, "ATC_RATE_R_MAX", "MC_ROLLRATE_MAX"),
    (PX4, "MC_ROLLRATE_MAX", "ATC_RATE_R_MAX"),
])
def test_the_rate_limit_fallback_names_the_connected_autopilots_own_parameters(profile, own, foreign):
    """An autopilot that serves no QL_SP_RATE_MAX (any real one): the console names its own
    rate-limit parameters, not PX4's on ArduCopter."""
    from types import SimpleNamespace
    from quadlink.companion.missionconfig import ParamValue
    from quadlink.companion.offboard import FlyConfig
    from quadlink.companion.setpoints import setup_loop
    from quadlink.offline.scenarios import load_scenario
    scn = load_scenario("nominal")
    params = {profile.hover_thrust_param: ParamValue(0.4, "autopilot"),
              profile.offboard_loss_param: ParamValue(1.0, "autopilot")}
    ms = SimpleNamespace(profile=profile, params=params, vehicle=Target(1, 1),
                         param=lambda name: params[name].value if name in params else None,
                         cfg=SimpleNamespace(hover_thrust_fallback=0.4))
    said = []
    cfg = FlyConfig(trajectory=scn.trajectory, trajectory_name="helix", model=scn.model)
    s = setup_loop(ms, cfg, lambda text, level="info": said.append(text), lambda: 0)
    line = next(t for t in said if t.startswith("body-rate setpoints limited"))
    assert s.encoder.rate_limit_rad_s == pytest.approx(math.radians(220.0))
    assert own in line and foreign not in line and "not read" in line, line
