"""The vehicle's autopilot state machine without any I/O: fake messages, a fake clock.

Fast and deterministic: arming refusals, mode table, offboard entry and loss timing,
auto-disarm, setpoint validation, parameter protocol, stream scheduling.
"""
import math
import os

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from sim_bridge import inner  # noqa: E402
from sim_bridge.autopilot import (TRANSITIONS, Autopilot, Event, IllegalTransition, Mode,  # noqa: E402
                                  VehicleState, _NedView, global_to_local, local_to_global,
                                  px4_custom_mode)
from sim_bridge.server import SimVehicle  # noqa: E402
from sim_bridge.vehicle_config import PARAM_DEFS, STREAM_NAMES, load_sim_config  # noqa: E402

GCS = 245, 191


def wire(msg, src=GCS):
    """Through a codec, so the message has a header (source system and component)."""
    tx = mavlink.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    rx = mavlink.MAVLink(None)
    return rx.parse_buffer(msg.pack(tx))[0]


def cmd(command, *params):
    p = list(params) + [0.0] * (7 - len(params))
    return wire(mavlink.MAVLink_command_long_message(1, 1, command, 0, *p))


def rates_sp(p=0.0, q=0.0, r=0.0, thrust=0.25):
    return wire(mavlink.MAVLink_set_attitude_target_message(
        0, 1, 1, mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE, [1, 0, 0, 0], p, q, r, thrust))


class Bench:
    """An autopilot, a vehicle state we choose, and a clock we move."""

    def __init__(self, cfg=None, **state):
        self.cfg = cfg or load_sim_config()
        self.ap = Autopilot(self.cfg)
        self.now = 0.0
        self.state = VehicleState.at_rest(**state)

    def send(self, msg, link="api"):
        self.ap.handle(msg, link, self.now, self.state)
        return self.ap.drain()

    def tick_until(self, t_end, dt=0.004):
        out = []
        while self.now < t_end - 1e-9:
            self.now += dt
            self.ap.tick(self.now, self.state)
        out += self.ap.drain()
        return out


def acks(out):
    return [m for _, m in out if m.get_type() == "COMMAND_ACK"]


def texts(out):
    """STATUSTEXTs, MAVLink 2 chunks (same non-zero id) joined."""
    joined, by_id = [], {}
    for _, m in out:
        if m.get_type() != "STATUSTEXT":
            continue
        if m.id == 0:
            joined.append(m.text)
        elif m.id in by_id:
            joined[by_id[m.id]] += m.text
        else:
            by_id[m.id] = len(joined)
            joined.append(m.text)
    return joined


def test_every_transition_is_one_table_entry_and_illegal_ones_raise():
    ap = Autopilot(load_sim_config())
    assert ap.mode is Mode.HOLD
    assert (Mode.LAND, Event.ARM) not in TRANSITIONS
    ap.fire(Event.REQUEST_LAND)
    with pytest.raises(IllegalTransition, match="arm.*AUTO.LAND"):
        ap.fire(Event.ARM)
    with pytest.raises(IllegalTransition):
        ap.fire(Event.TAKEOFF_DONE)
    assert ap.mode is Mode.LAND  # a refused event changes nothing


def test_custom_mode_encoding_is_px4s():
    # px4_custom_mode.h: main mode in bits 16-23, sub mode in bits 24-31
    assert px4_custom_mode(4, 3) == 0x03040000  # AUTO.LOITER
    assert px4_custom_mode(6) == 0x00060000  # OFFBOARD
    ap = Autopilot(load_sim_config())
    assert ap.custom_mode == px4_custom_mode(4, 3)


def test_arming_accepted_when_level_and_landed():
    b = Bench()
    out = b.send(cmd(400, 1))
    assert [a.result for a in acks(out)] == [mavlink.MAV_RESULT_ACCEPTED]
    assert acks(out)[0].target_system == 245 and acks(out)[0].target_component == 191
    assert b.ap.armed


@pytest.mark.parametrize("state, reason", [
    (dict(landed=False), "not landed"),
    (dict(crash_reason="touchdown at 3.0 m/s"), "crashed"),
])
def test_arming_refused_with_reason(state, reason):
    b = Bench(**state)
    out = b.send(cmd(400, 1))
    assert acks(out)[0].result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert any("Arming denied" in t and reason in t for t in texts(out)), texts(out)
    assert not b.ap.armed


def test_arming_refused_when_tilted():
    b = Bench()
    b.state = VehicleState(0.0, (0.0,) * 6 + (0.7, 0.0, 0.0) + (0.0,) * 3)
    out = b.send(cmd(400, 1))
    assert acks(out)[0].result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert any("tilted 40 deg (limit 30 deg)" in t for t in texts(out)), texts(out)


def test_arming_refused_in_land_mode_and_offboard_without_stream():
    b = Bench()
    b.send(cmd(176, 1, 4, 6))  # AUTO.LAND
    out = b.send(cmd(400, 1))
    assert acks(out)[0].result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert any("not possible in AUTO.LAND" in t for t in texts(out))
    out = b.send(cmd(176, 1, 6))  # OFFBOARD with no setpoint ever
    assert acks(out)[0].result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert any("OFFBOARD denied: no setpoints" in t for t in texts(out)), texts(out)
    assert b.ap.mode is Mode.LAND


def test_disarm_in_air_refused_unless_forced():
    b = Bench()
    b.send(cmd(400, 1))
    b.state = VehicleState(0.0, (0.0, 0.0, 3.0) + (0.0,) * 9, landed=False)
    out = b.send(cmd(400, 0))
    assert acks(out)[0].result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert any("not landed" in t for t in texts(out))
    out = b.send(cmd(400, 0, 21196))
    assert acks(out)[0].result == mavlink.MAV_RESULT_ACCEPTED and not b.ap.armed


def test_manual_and_mission_modes_refused_with_reason():
    b = Bench()
    for main, sub, words in ((3, 0, "POSCTL needs manual control"), (4, 4, "no mission")):
        out = b.send(cmd(176, 1, main, sub))
        assert acks(out)[0].result == mavlink.MAV_RESULT_DENIED
        assert any(words in t for t in texts(out)), texts(out)


def test_unknown_command_is_unsupported():
    b = Bench()
    out = b.send(cmd(mavlink.MAV_CMD_DO_SET_SERVO, 1, 1500))
    assert [(a.command, a.result) for a in acks(out)] == [(mavlink.MAV_CMD_DO_SET_SERVO, mavlink.MAV_RESULT_UNSUPPORTED)]


def test_command_for_another_system_is_ignored():
    b = Bench()
    out = b.send(wire(mavlink.MAVLink_command_long_message(7, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)))
    assert out == [] and not b.ap.armed


def test_offboard_entry_needs_a_fresh_setpoint():
    b = Bench()
    b.send(rates_sp())
    b.now = 0.6  # older than offboard_entry_fresh_s = 0.5 s
    out = b.send(cmd(176, 1, 6))
    assert acks(out)[0].result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    b.send(rates_sp())
    out = b.send(cmd(176, 1, 6))
    assert acks(out)[0].result == mavlink.MAV_RESULT_ACCEPTED and b.ap.mode is Mode.OFFBOARD


def _offboard_in_air(b):
    b.send(rates_sp())
    b.send(cmd(400, 1))
    b.send(cmd(176, 1, 6))
    b.state = VehicleState(b.now, (0.0, 0.0, 3.0) + (0.0,) * 9, landed=False)
    assert b.ap.mode is Mode.OFFBOARD and b.ap.armed


def test_offboard_loss_holds_after_com_of_loss_t_then_lands_after_delay():
    b = Bench()
    _offboard_in_air(b)
    t_loss = b.ap.params["COM_OF_LOSS_T"]
    delay = b.ap.params["QL_OF_LAND_T"]
    # a stream at 10 Hz keeps offboard
    for _ in range(20):
        b.tick_until(b.now + 0.1)
        b.send(rates_sp())
    assert b.ap.mode is Mode.OFFBOARD
    last_sp = b.now
    b.tick_until(last_sp + t_loss - 0.01)
    assert b.ap.mode is Mode.OFFBOARD
    out = b.tick_until(last_sp + t_loss + 0.01)
    assert b.ap.mode is Mode.HOLD and b.ap.failsafe
    assert any("offboard setpoints lost" in t for t in texts(out)), texts(out)
    assert isinstance(b.ap.tick(b.now, b.state), inner.PositionDemand)
    b.tick_until(last_sp + t_loss + delay - 0.01)
    assert b.ap.mode is Mode.HOLD
    out = b.tick_until(last_sp + t_loss + delay + 0.01)
    assert b.ap.mode is Mode.LAND
    assert any("Failsafe: landing" in t for t in texts(out))
    # touchdown, then auto-disarm after COM_DISARM_LAND
    b.state = VehicleState(b.now, (0.0,) * 12, landed=True)
    t_down = b.now
    b.tick_until(t_down + b.ap.params["COM_DISARM_LAND"] - 0.01)
    assert b.ap.armed
    out = b.tick_until(t_down + b.ap.params["COM_DISARM_LAND"] + 0.01)
    assert not b.ap.armed and b.ap.mode is Mode.HOLD
    assert any("auto-disarmed" in t for t in texts(out))


def test_a_user_mode_change_during_the_failsafe_cancels_the_landing():
    b = Bench()
    _offboard_in_air(b)
    b.tick_until(b.now + 1.1)
    assert b.ap.failsafe
    b.send(cmd(176, 1, 4, 3))  # the user confirms Hold
    b.tick_until(b.now + 10.0)
    assert b.ap.mode is Mode.HOLD and not b.ap.failsafe


def test_preflight_auto_disarm_when_never_taking_off():
    b = Bench()
    b.send(cmd(400, 1))
    out = b.tick_until(b.ap.params["COM_DISARM_PRFLT"] + 0.01)
    assert not b.ap.armed
    assert any("no takeoff" in t for t in texts(out))


def test_crash_disarms_and_says_why():
    b = Bench()
    _offboard_in_air(b)
    b.state = VehicleState(b.now, (0.0,) * 12, landed=True, crash_reason="touchdown at 4.00 m/s (limit 2.00 m/s)")
    out = b.tick_until(b.now + 0.01)
    assert not b.ap.armed
    assert any(t.startswith("Crash: touchdown at 4.00 m/s") for t in texts(out)), texts(out)


@pytest.mark.parametrize("msg, words", [
    (rates_sp(thrust=float("nan")), "thrust nan"),
    (rates_sp(thrust=1.2), "outside [0, 1]"),
    (rates_sp(p=float("inf")), "non-finite body rate"),
    (rates_sp(q=11.0), "beyond +-10"),
    (wire(mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 7, [2, 0, 0, 0], 0, 0, 0, 0.5)), "norm 2.000"),
    (wire(mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 128 | 4, [1, 0, 0, 0], 0, 0, 0, 0.5)),
     "must give all three rates"),
    (wire(mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b110111111000, float("nan"), 0, -2, 0, 0, 0, 0, 0, 0, 0, 0)),
     "position[x] = nan"),
    (wire(mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_BODY_NED, 0b110111111000, 0, 0, -2, 0, 0, 0, 0, 0, 0, 0, 0)),
     "frame 8 unsupported"),
    (wire(mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b110111111111, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)),
     "axis x has no position"),
    (wire(mavlink.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [0, 1.5, 0, 0.5, 0, 0, 0, 0])),
     "beyond +-1"),
    (wire(mavlink.MAVLink_set_actuator_control_target_message(0, 2, 1, 1, [0, 0, 0, 0.5, 0, 0, 0, 0])),
     "group 2 unsupported"),
])
def test_bad_setpoints_are_rejected_counted_and_reported_not_clamped(msg, words):
    b = Bench()
    out = b.send(msg)
    assert b.ap.stats.setpoints_rejected == 1 and b.ap.stats.setpoints_accepted == 0
    assert any(words in t for t in texts(out)), texts(out)
    # a rejected setpoint does not count as a stream for OFFBOARD entry
    assert acks(b.send(cmd(176, 1, 6)))[0].result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED


def test_rejection_texts_are_rate_limited():
    b = Bench()
    n_text = 0
    for k in range(100):
        b.now = 0.01 * k  # 1 s of a 100 Hz stream of bad setpoints
        n_text += len(texts(b.send(rates_sp(thrust=2.0))))
    assert b.ap.stats.setpoints_rejected == 100
    assert n_text == 1


def test_rate_setpoints_are_frd_converted_to_flu():
    b = Bench()
    b.send(rates_sp(0.1, 0.2, 0.3, 0.4))
    d = b.ap._offboard_demand
    assert d.rate_flu_rad_s == pytest.approx((0.1, -0.2, -0.3)) and d.thrust_norm == pytest.approx(0.4)


def test_position_setpoint_type_mask_and_frames():
    b = Bench()
    # velocity-only in z, position in x/y, yaw 90 deg (east) in NED
    mask = 4 | 8 | 16 | 64 | 128 | 256 | 2048  # ignore z position, vx, vy, acceleration, yaw rate
    b.send(wire(mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, mask, 1.0, 2.0, 0.0, 0.0, 0.0, -0.5, 0, 0, 0, math.pi / 2, 0)))
    d = b.ap._offboard_demand
    assert d.pos_nwu_m[:2] == (1.0, -2.0) and math.isnan(d.pos_nwu_m[2])
    assert math.isnan(d.vel_nwu_m_s[0]) and d.vel_nwu_m_s[2] == 0.5
    assert d.yaw_rad == pytest.approx(-math.pi / 2) and math.isnan(d.yaw_rate_rad_s)


def test_params_list_read_set_and_refusals():
    b = Bench()
    out = b.send(wire(mavlink.MAVLink_param_request_list_message(1, 1)))
    values = {m.param_id: m for _, m in out}
    assert len(values) == len(PARAM_DEFS) == out[0][1].param_count
    for name in ("COM_OF_LOSS_T", "MPC_THR_HOVER", "QL_MASS_KG", "QL_ROT_MAX", "QL_KP", "QL_CD", "QL_ARM_M",
                 "QL_LOCKSTEP_HZ", "MC_ROLLRATE_P", "MIS_TAKEOFF_ALT"):
        assert name in values
    v = b.cfg.vehicle
    assert values["MPC_THR_HOVER"].param_value == pytest.approx(
        v.mass_kg * v.g_m_s2 / (4 * v.kp_n_s2 * v.rotor_speed_max_rad_s ** 2), rel=1e-6)
    out = b.send(wire(mavlink.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 2.5, 9)))
    assert out[-1][1].param_id == "COM_OF_LOSS_T" and out[-1][1].param_value == 2.5
    assert b.ap.params["COM_OF_LOSS_T"] == 2.5
    for pid, val, words in ((b"NO_SUCH_PARAM", 1.0, "unknown parameter"),
                            (b"COM_OF_LOSS_T", float("nan"), "must be finite"),
                            (b"COM_OF_LOSS_T", 1e6, "outside"),
                            (b"QL_MASS_KG", 1.0, "read-only"),
                            (b"QL_LOCKSTEP_HZ", 300.0, "whole number")):
        out = b.send(wire(mavlink.MAVLink_param_set_message(1, 1, pid, val, 9)))
        assert any(words in t for t in texts(out)), (pid, texts(out))
    assert b.ap.params["COM_OF_LOSS_T"] == 2.5 and b.ap.params["QL_MASS_KG"] == v.mass_kg
    out = b.send(wire(mavlink.MAVLink_param_request_read_message(1, 1, b"QL_ROT_MAX", -1)))
    assert out[0][1].param_value == v.rotor_speed_max_rad_s


def test_gain_parameter_reaches_the_inner_loops():
    veh = SimVehicle(load_sim_config())
    veh.handle(wire(mavlink.MAVLink_param_set_message(1, 1, b"MC_ROLL_P", 4.0, 9)), "api")
    veh.advance(4)
    assert veh.inner.gains.mc_roll_p == 4.0 and veh.inner.att.p[0] == 4.0


def test_long_statustext_is_chunked():
    b = Bench()
    b.ap.statustext(6, "x" * 120)
    chunks = [m for _, m in b.ap.drain()]
    assert [c.chunk_seq for c in chunks] == [0, 1, 2] and len({c.id for c in chunks}) == 1 and chunks[0].id
    assert "".join(c.text for c in chunks) == "x" * 120


def test_streams_follow_their_rates_and_set_message_interval():
    b = Bench()
    api_rate = b.cfg.rates["api"]["ATTITUDE"]
    counts = {}
    t = 0.0
    for _ in range(250):  # 1 s at 250 Hz
        b.ap.telemetry(t, b.state)
        t += 0.004
    for link, m in b.ap.drain():
        counts[(link, m.get_type())] = counts.get((link, m.get_type()), 0) + 1
    assert counts[("api", "ATTITUDE")] == pytest.approx(api_rate, abs=1)
    assert counts[("gcs", "ATTITUDE")] == pytest.approx(b.cfg.rates["gcs"]["ATTITUDE"], abs=1)
    out = b.send(cmd(511, mavlink.MAVLINK_MSG_ID_ATTITUDE, 1e6 / 40.0))
    assert acks(out)[0].result == mavlink.MAV_RESULT_ACCEPTED
    assert b.ap.stream_rate_hz("api", "ATTITUDE") == pytest.approx(40.0)
    assert b.ap.stream_rate_hz("gcs", "ATTITUDE") == b.cfg.rates["gcs"]["ATTITUDE"]  # per link
    out = b.send(cmd(511, mavlink.MAVLINK_MSG_ID_ATTITUDE, 1000.0))  # 1 kHz: beyond the tick rate
    assert acks(out)[0].result == mavlink.MAV_RESULT_DENIED
    out = b.send(cmd(511, mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, 1e4))
    assert acks(out)[0].result == mavlink.MAV_RESULT_UNSUPPORTED


def test_every_stream_encodes():
    b = Bench()
    b.ap.tick(0.0, b.state)
    for name in STREAM_NAMES:
        b.ap._streams["api"][name] = [0.004, 0.0]
    b.ap.telemetry(0.0, b.state)
    sent = {m.get_type() for _, m in b.ap.drain()}
    assert set(STREAM_NAMES) <= sent
    codec = mavlink.MAVLink(None)
    for name in STREAM_NAMES + ("AUTOPILOT_VERSION",):  # and each packs (field ranges)
        b.ap._encode(name, 0.0, _NedView.of(b.state)).pack(codec)


def test_timesync_is_answered_with_sim_time():
    b = Bench()
    b.now = 1.5
    out = b.send(wire(mavlink.MAVLink_timesync_message(0, 123456)))
    assert out[0][1].tc1 == 1_500_000_000 and out[0][1].ts1 == 123456


def test_geodesy_round_trip_and_direction():
    lat0, lon0 = 47.397742, 8.545594
    lat, lon = local_to_global(100.0, -50.0, lat0, lon0)
    assert lat > lat0 and lon < lon0
    n, e = global_to_local(lat, lon, lat0, lon0)
    assert n == pytest.approx(100.0, abs=1e-6) and e == pytest.approx(-50.0, abs=1e-6)
    lat_n, lon_n = local_to_global(100.0, 0.0, lat0, lon0)
    assert lon_n == pytest.approx(lon0, abs=1e-12)
    assert lat_n - lat0 == pytest.approx(math.degrees(100.0 / 6371000.0), rel=1e-9)


def test_sim_vehicle_takes_off_holds_and_lands_without_network():
    veh = SimVehicle(load_sim_config())
    veh.handle(cmd(400, 1), "api")
    veh.handle(cmd(22, 0, 0, 0, 0, 0, 0, float("nan")), "api")
    veh.advance(8000)
    assert veh.ap.mode is Mode.HOLD
    assert veh.physics.x[2] == pytest.approx(veh.ap.params["MIS_TAKEOFF_ALT"], abs=0.1)
    veh.handle(cmd(21), "api")
    veh.advance(8000)
    assert veh.physics.landed and not veh.ap.armed and veh.physics.crash is None


def test_scenario_sets_the_true_vehicle_and_disturbance_and_hold_rejects_it():
    from quadlink.cli.sim import apply_scenario
    base = load_sim_config()
    cfg = apply_scenario(base, "disturbed_unknown_drag")
    assert cfg.scenario_name == "disturbed_unknown_drag"
    assert cfg.vehicle.kfx_n_s_m == 0.25 and base.vehicle.kfx_n_s_m != 0.25
    assert cfg.vehicle.mass_kg == base.vehicle.mass_kg
    veh = SimVehicle(cfg)
    assert veh.physics.disturbance is not None
    veh.handle(cmd(400, 1), "api")
    veh.handle(cmd(22, 0, 0, 0, 0, 0, 0, float("nan")), "api")
    veh.advance(10000)
    worst = 0.0
    for _ in range(50):  # 5 s of Hold under a 0.5-0.8 m/s^2 disturbance
        veh.advance(100)
        x = veh.physics.x
        worst = max(worst, math.dist(x[:3], veh.ap._target))
    assert veh.ap.mode is Mode.HOLD and worst < 0.3


def test_unknown_scenario_is_a_config_error():
    from quadlink.base.config import ConfigError
    from quadlink.cli.sim import apply_scenario
    with pytest.raises(ConfigError, match="unknown scenario 'nominl'.*did you mean 'nominal'"):
        apply_scenario(load_sim_config(), "nominl")


def test_pymavlinks_px4_mode_map_round_trips():
    """MAVProxy and mavutil name PX4 modes with pymavlink's px4_map / interpret_px4_mode."""
    from pymavlink import mavutil
    b = Bench()
    b.send(rates_sp())
    for name in ("TAKEOFF", "LOITER", "OFFBOARD", "LAND", "RTL"):
        if name == "RTL":
            b.state = VehicleState(b.now, (0.0, 0.0, 3.0) + (0.0,) * 9, landed=False)
        base, main, sub = mavutil.px4_map[name]
        out = b.send(cmd(176, base, main, sub))
        assert acks(out)[0].result == mavlink.MAV_RESULT_ACCEPTED, (name, texts(out))
        assert mavutil.interpret_px4_mode(0, b.ap.custom_mode) == name


def test_reposition_goes_to_a_global_point_in_hold():
    b = Bench()
    b.send(cmd(400, 1))
    b.state = VehicleState(0.0, (0.0, 0.0, 3.0) + (0.0,) * 9, landed=False)
    lat, lon = local_to_global(10.0, 5.0, b.cfg.home.lat_deg, b.cfg.home.lon_deg)
    # as PX4 main (1.18 dev): COMMAND_INT in MAV_FRAME_GLOBAL_INT only, any other frame answered
    # MAV_RESULT_COMMAND_UNSUPPORTED_MAV_FRAME (9)
    for frame, alt in ((mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 4.0), (mavlink.MAV_FRAME_GLOBAL, b.cfg.home.alt_m + 4.0)):
        out = b.send(wire(mavlink.MAVLink_command_int_message(
            1, 1, frame, mavlink.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, 90.0, round(lat * 1e7), round(lon * 1e7), alt)))
        assert acks(out)[0].result == 9, frame
    out = b.send(wire(mavlink.MAVLink_command_int_message(
        1, 1, mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_CMD_DO_REPOSITION, 0, 0,
        -1, 0, 0, 90.0, round(lat * 1e7), round(lon * 1e7), b.cfg.home.alt_m + 4.0)))
    assert acks(out)[0].result == mavlink.MAV_RESULT_ACCEPTED
    assert b.ap.mode is Mode.HOLD
    assert b.ap._target == pytest.approx((10.0, -5.0, 4.0), abs=0.02)  # NWU: east is -y
    assert b.ap._target_yaw == pytest.approx(-math.pi / 2)


def test_rtl_climbs_returns_home_and_lands():
    veh = SimVehicle(load_sim_config())
    veh.handle(cmd(400, 1), "api")
    veh.handle(cmd(22, 0, 0, 0, 0, 0, 0, float("nan")), "api")
    veh.advance(6000)
    lat, lon = local_to_global(8.0, -6.0, veh.cfg.home.lat_deg, veh.cfg.home.lon_deg)
    veh.handle(wire(mavlink.MAVLink_command_int_message(  # COMMAND_INT: float32 lat/lon lose ~0.4 m
        1, 1, mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, float("nan"),
        round(lat * 1e7), round(lon * 1e7), veh.cfg.home.alt_m + 3.0)), "api")
    overshoot = 0.0
    for _ in range(90):  # a straight line on a speed profile (no jerk limit: a little overshoot)
        veh.advance(100)
        overshoot = max(overshoot, veh.physics.x[0] - 8.0)
    x = veh.physics.x
    assert (x[0], -x[1], x[2]) == pytest.approx((8.0, -6.0, 3.0), abs=0.05)  # NED north 8, east -6
    assert overshoot < 0.5
    veh.handle(cmd(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH), "api")
    assert veh.ap.mode is Mode.RTL
    peak = 0.0
    for _ in range(300):
        veh.advance(100)
        peak = max(peak, veh.physics.x[2])
        if not veh.ap.armed:
            break
    x = veh.physics.x
    assert peak == pytest.approx(veh.ap.params["RTL_RETURN_ALT"], abs=0.3)
    assert not veh.ap.armed and veh.physics.landed and veh.physics.crash is None
    assert math.hypot(x[0], x[1]) < 0.1


def test_config_typos_name_file_line_and_key(tmp_path):
    from quadlink.base.config import ConfigError
    vehicle = load_sim_config().path.parent / "vehicle.toml"
    bad = tmp_path / "sim.toml"
    bad.write_text(f'vehicle_file = "{vehicle}"\n[failsafe]\noffboard_los_timeout_s = 2.0\n')
    with pytest.raises(ConfigError, match=r"sim.toml:3: key 'failsafe.offboard_los_timeout_s'.*did you mean 'offboard_loss_timeout_s'"):
        load_sim_config(bad)
    bad.write_text(f'vehicle_file = "{vehicle}"\n[rates.api]\nATTITUDES = 50\n')
    with pytest.raises(ConfigError, match="not a message the vehicle streams.*did you mean 'ATTITUDE'"):
        load_sim_config(bad)
    bad.write_text(f'vehicle_file = "{vehicle}"\n[timing]\nlockstep_hz = 300.0\n')
    with pytest.raises(ConfigError, match="whole number of 1 ms physics steps"):
        load_sim_config(bad)
    bad.write_text(f'vehicle_file = "{vehicle}"\n[gains]\nmc_roll_p = nan\n')
    with pytest.raises(ConfigError, match="must be finite"):
        load_sim_config(bad)
