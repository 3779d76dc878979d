"""Attitude setpoints (`quadlink fly --setpoint attitude`) to ArduCopter and the bundled vehicle
as ArduCopter.

ArduCopter 4.5+ takes the three FRD body rates of a SET_ATTITUDE_TARGET that carries an
attitude (GCS_Mavlink.cpp handle_message_set_attitude_target: all three or none) into
ModeGuided::set_angle and AC_AttitudeControl::input_quaternion, which feeds them forward to the
rate loop. Sent as the bare desired attitude (type_mask 7) the bundled ArduPilot lagged it, and
absmc-ext's adaptive switching gain climbed on the lag into a growing roll oscillation (nominal,
20 s: steady RMS 51.7 mm against 0.368 mm with rate setpoints; roll error amplitude 0.16, 0.35,
0.69 rad over the thirds). The ArduPilot profile now sends the desired attitude's body rates
beside it (type_mask 0), and the bundled ArduPilot's attitude loop feeds them forward; PX4's
setpoints are unchanged (led, type_mask 3)."""
from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path
from types import SimpleNamespace

import pytest
from hypothesis import given, settings, strategies as st

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from controllers.types import Command, Diagnostics  # noqa: E402
from quadlink.base import frames  # noqa: E402
from quadlink.cli.sim import make_server  # noqa: E402
from quadlink.companion.messages import Target  # noqa: E402
from quadlink.companion.offboard import fly  # noqa: E402
from quadlink.companion.profiles import ARDUPILOT, PX4  # noqa: E402
from quadlink.companion.setpoints import SetpointEncoder, setup_loop  # noqa: E402
from sim_bridge import inner  # noqa: E402
from sim_bridge.server import SimVehicle  # noqa: E402
from sim_bridge.vehicle_config import load_sim_config  # noqa: E402

from test_attitude_setpoints import roll_error_by_thirds  # noqa: E402
from test_fly_support import fly_config, free_udp_port  # noqa: E402

HOVER = 0.25
RATE_MAX = 3.8  # QL_SP_RATE_MAX served to the encoder [rad/s]
SERVED = {"ArduPilot": {"MOT_THST_HOVER": HOVER, "GUID_TIMEOUT": 3.0, "ATC_ANGLE_BOOST": 0.0,
                        "QL_SP_RATE_MAX": RATE_MAX},
          "PX4": {"MPC_THR_HOVER": HOVER, "COM_OF_LOSS_T": 1.0, "QL_SP_RATE_MAX": RATE_MAX}}


class _Mission:
    """What setup_loop reads of a mission: the profile and the parameters the autopilot served."""

    def __init__(self, profile):
        self.profile = profile
        self.served = SERVED[profile.name]
        self.params = {k: SimpleNamespace(value=v, source="autopilot") for k, v in self.served.items()}
        self.vehicle = Target()
        self.cfg = SimpleNamespace(hover_thrust_fallback=HOVER)

    def param(self, name):
        return self.served.get(name)


def _encoder(profile, log_dir, said=None):
    """The attitude-setpoint encoder the flight builds for this autopilot (setup_loop)."""
    cfg = fly_config(0, log_dir, setpoint="attitude")
    say = (lambda text, level="info": said.append((level, text))) if said is not None else (lambda *a: None)
    return setup_loop(_Mission(profile), cfg, say, lambda: 0).encoder


def _wire(msg):
    tx = mavlink2.MAVLink(None, srcSystem=245, srcComponent=191)
    return mavlink2.MAVLink(None).parse_buffer(msg.pack(tx))[0]


def _cmd(euler_d):
    return Command(4.0, (0.0, 0.0, 0.0), euler_d, (0.0, 0.0, 0.0), Diagnostics())


def _body_rates_frd(euler, euler_rate):
    """W(eta) eta_dot written out (NWU/FLU), then FLU -> FRD: what ArduCopter must be sent."""
    phi, th, _ = euler
    dphi, dth, dpsi = euler_rate
    p = dphi - math.sin(th) * dpsi
    q = math.cos(phi) * dth + math.sin(phi) * math.cos(th) * dpsi
    r = -math.sin(phi) * dth + math.cos(phi) * math.cos(th) * dpsi
    return (p, -q, -r)


def test_arducopter_gets_the_attitude_with_its_frd_body_rates_and_type_mask_0(tmp_path):
    said = []
    enc = _encoder(ARDUPILOT, tmp_path, said)
    msg = _wire(enc.encode(_cmd((0.0, 0.0, 0.0)), (0.0, 0.0, 0.0), (0.3, 0.2, 0.1))[0])
    assert msg.get_type() == "SET_ATTITUDE_TARGET" and msg.type_mask == 0  # attitude, 3 rates, thrust
    # level: NWU Euler rates (0.3, 0.2, 0.1) are FLU body rates, FRD (0.3, -0.2, -0.1)
    assert (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate) == pytest.approx((0.3, -0.2, -0.1), abs=1e-7)
    euler_d, rate_d = (0.1, -0.2, 0.3), (0.5, -0.4, 0.2)
    msg = _wire(enc.encode(_cmd(euler_d), (0.0, 0.0, 0.0), rate_d)[0])
    assert msg.type_mask == 0
    rates = (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate)
    assert rates == pytest.approx(_body_rates_frd(euler_d, rate_d), abs=1e-6)
    # the law's own attitude, not led (FRD->NED: roll kept, pitch and yaw negated)
    assert frames.quat_to_euler(tuple(msg.q)) == pytest.approx((0.1, 0.2, -0.3), abs=1e-6)
    assert msg.thrust == pytest.approx(4.0 / (enc.thrust.thrust_max_n), rel=1e-6)
    # limited to QL_SP_RATE_MAX as rate setpoints are, and counted
    msg = _wire(enc.encode(_cmd((0.0, 0.0, 0.0)), (0.0, 0.0, 0.0), (5.0, 0.0, 0.0))[0])
    assert msg.body_roll_rate == pytest.approx(RATE_MAX) and enc.rate_saturations == 1
    assert not any(level == "warn" for level, _ in said), said
    assert any("carry the desired attitude's body rates" in text for _, text in said), said


def test_px4_still_gets_the_led_attitude_with_the_yaw_rate_only(tmp_path):
    said = []
    enc = _encoder(PX4, tmp_path, said)
    plain = SetpointEncoder("attitude", Target(), enc.thrust, attitude_lead_s=(1 / 6.5, 1 / 6.5))
    euler_d, rate_d = (0.1, -0.2, 0.3), (0.5, -0.4, 0.2)
    msg = _wire(enc.encode(_cmd(euler_d), (0.0, 0.0, 0.0), rate_d)[0])
    ref = _wire(plain.encode(_cmd(euler_d), (0.0, 0.0, 0.0), rate_d)[0])
    assert msg.type_mask == 3 and (msg.body_roll_rate, msg.body_pitch_rate) == (0.0, 0.0)
    assert msg.body_yaw_rate == pytest.approx(-0.2)  # NED yaw rate of the NWU psi_dot 0.2
    assert tuple(msg.q) == tuple(ref.q) and msg.thrust == ref.thrust
    assert frames.quat_to_euler(tuple(msg.q)) != pytest.approx((0.1, 0.2, -0.3), abs=1e-3)  # led
    assert any("led by their rate" in text for _, text in said)


VEHICLE = SimVehicle(load_sim_config().with_autopilot("ardupilot"))
ENCODER = _encoder(ARDUPILOT, Path(tempfile.gettempdir()))
VEHICLE.handle(_wire(mavlink2.MAVLink_set_mode_message(1, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 20)), "api")


@settings(max_examples=60, deadline=None)
@given(st.tuples(st.floats(-0.4, 0.4), st.floats(-0.4, 0.4), st.floats(-3.0, 3.0)),
       st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)))
def test_the_bundled_ardupilots_attitude_loop_turns_the_setpoints_rates_into_its_rate_setpoint(euler_d, rate_d):
    """Encoded as the flight does on ArduPilot, sent through pymavlink, parsed by the bundled
    vehicle as ArduCopter (GUIDED_NOGPS) and fed to its attitude loop with the vehicle exactly
    on the desired attitude: the rate setpoint is the desired attitude's body rate
    W(eta_d) eta_dot_d on all three axes, to 1e-5 rad/s (float32 on the wire)."""
    assert VEHICLE.ap.commander.mode.name == "GUIDED_NOGPS"
    msg = ENCODER.encode(_cmd(euler_d), (0.0, 0.0, 0.0), rate_d)[0]
    VEHICLE.handle(_wire(msg), "api")
    demand = VEHICLE.ap.setpoints.demand
    assert isinstance(demand, inner.AttitudeDemand)
    rate_sp = VEHICLE.inner.att.update(frames.euler_to_quat(euler_d), demand.q_nwu,
                                       demand.yaw_rate_ff_rad_s, demand.rate_ff_flu_rad_s)
    want = frames.euler_rates_to_body_rates(euler_d, rate_d)
    assert rate_sp == pytest.approx(want, abs=1e-5)


def test_between_setpoints_the_desired_attitude_turns_on_by_its_rate_and_a_partial_set_is_refused():
    """ArduCopter's input_quaternion advances the desired attitude by its body rate every loop
    until the next setpoint: after n ticks of dt the vehicle tracks q_d turned by w n dt. A
    SET_ATTITUDE_TARGET with some but not all of the rates is refused whole (ArduCopter stops
    GUIDED on it)."""
    il = VEHICLE.inner
    il.reset()
    w, dt = (0.4, -0.3, 0.2), 0.004
    q_d = frames.euler_to_quat((0.1, 0.05, 0.3))
    demand = inner.AttitudeDemand(q_d, HOVER, rate_ff_flu_rad_s=w)
    x = (0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.1, 0.05, 0.3, 0.0, 0.0, 0.0)
    for _ in range(6):
        il.update(x, demand, dt, False, False)
    n = math.sqrt(sum(v * v for v in w))
    a = 0.5 * n * 5 * dt  # the first tick tracks q_d itself
    want = inner.q_mul(q_d, (math.cos(a), *(math.sin(a) * v / n for v in w)))
    assert il.status.q_sp_nwu == pytest.approx(want, abs=1e-12)
    rejected = VEHICLE.ap.stats.setpoints_rejected
    VEHICLE.handle(_wire(mavlink2.MAVLink_set_attitude_target_message(
        0, 1, 1, 3, [1.0, 0.0, 0.0, 0.0], 0.1, 0.2, 0.3, 0.5)), "api")
    assert VEHICLE.ap.stats.setpoints_rejected == rejected + 1


@pytest.mark.slow
def test_an_attitude_setpoint_flight_on_the_bundled_ardupilot_tracks_like_a_rate_flight(tmp_path):
    """absmc-ext, nominal, lockstep, 100 Hz, 20 s (steady window t >= 10 s) on the bundled
    vehicle as ArduCopter. Measured: steady RMS 0.381 mm (rate setpoints: 0.368 mm; before the
    rates were sent, 51.7 mm); bound 1.2x, as the lockstep rate flights'. The roll error
    phi - phi_d: amplitude 0.095, 3.8e-5, 3.6e-5 rad over the three thirds (before: 0.16, 0.35,
    0.69 rad); the last third must not exceed the middle one by more than 1 mrad."""
    dead = free_udp_port()
    srv = make_server(None, "nominal", autopilot="ardupilot", lockstep=True, tcp_port=0,
                      udp_bind_port=0, udp_remote_port=dead)
    srv.start()
    try:
        res = fly(fly_config(srv.ports["gcs"], tmp_path, controller="absmc-ext", scenario="nominal",
                             setpoint="attitude", rate_hz=100.0, duration_s=20.0, mission=dict(allow_param_write=True)))
        stats = srv.vehicle.ap.stats
    finally:
        srv.stop()
    assert res.exit_code == 0, res.reason
    assert res.lockstep and stats.setpoints_accepted >= 2000  # (the takeoff's clock messages are refused)
    steady = res.metrics["steady_rms_error_m"]
    amps = roll_error_by_thirds(res.log, 20.0)
    print(f"\nattitude setpoints on ArduPilot, absmc-ext nominal: steady RMS {1e3 * steady:.3f} mm; "
          f"roll error amplitude by thirds {', '.join(f'{a:.2g}' for a in amps)} rad")
    assert steady <= 1.2 * 0.381e-3, steady
    assert amps[2] <= amps[1] + 1e-3, amps
    assert any("carry the desired attitude's body rates" in text for _, _, text in res.events)
