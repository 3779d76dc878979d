"""Attitude setpoints (`quadlink fly --setpoint attitude`) against a PX4-style attitude loop.

PX4 drops the roll and pitch rates of a SET_ATTITUDE_TARGET that carries an attitude (its
mavlink receiver keeps only the yaw rate, as yaw_sp_move_rate) and its attitude loop is a P on
the quaternion error. Sent as the bare desired attitude, the vehicle lagged it by its rate
over MC_ROLL_P, and absmc-ext's adaptive switching gain climbed on the error that lag made
until the roll loop oscillated and grew (nominal, 20 s: steady RMS 52.3 mm against 0.37 mm
with rate setpoints; roll error amplitude 0.16, 0.35, 0.69 rad over the three thirds). The
companion now leads the attitude by its rate over the autopilot's gain
(quadlink.companion.setpoints.lead_attitude), so that the P loop's output is the rate the law
wanted."""
from __future__ import annotations

import math
import os

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from controllers.params import ModelParams  # noqa: E402
from controllers.types import Command, Diagnostics  # noqa: E402
from quadlink.base import frames  # noqa: E402
from quadlink.companion.messages import Target  # noqa: E402
from quadlink.companion.offboard import fly  # noqa: E402
from quadlink.companion.profiles import ARDUPILOT, PX4  # noqa: E402
from quadlink.companion.setpoints import SetpointEncoder, ThrustScale, attitude_lead  # noqa: E402
from sim_bridge import inner  # noqa: E402
from sim_bridge.server import SimVehicle  # noqa: E402
from sim_bridge.vehicle_config import load_sim_config  # noqa: E402

from test_fly_support import fly_config, vehicle_thread  # noqa: E402

MODEL = ModelParams()
SCALE = ThrustScale(MODEL.thrust_max_n, MODEL.mass_kg * MODEL.g_m_s2 / MODEL.thrust_max_n)
K_PX4 = 6.5  # MC_ROLL_P, MC_PITCH_P: PX4's defaults and the bundled vehicle's


def _wire(msg):
    tx = mavlink2.MAVLink(None, srcSystem=245, srcComponent=191)
    return mavlink2.MAVLink(None).parse_buffer(msg.pack(tx))[0]


VEHICLE = SimVehicle(load_sim_config())


@settings(max_examples=60, deadline=None)
@given(st.tuples(st.floats(-0.4, 0.4), st.floats(-0.4, 0.4), st.floats(-3.0, 3.0)),
       st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)))
def test_the_vehicles_attitude_loop_turns_a_led_attitude_into_the_desired_rate(euler_d, rate_d):
    """Encoded, sent through pymavlink, parsed by the bundled vehicle as PX4 parses it and fed
    to its attitude loop with the vehicle exactly on the desired attitude: the rate setpoint
    is the desired attitude's body rate W(eta_d) eta_dot_d. Roll and pitch to 1e-5 rad/s (the
    lead inverts PX4's P exactly; float32 on the wire); yaw to |sin(phi) theta_dot|, the
    body-z part of the pitch rate, which is not led (PX4 weighs yaw errors down) - the yaw
    rate itself comes as the yaw feed-forward."""
    enc = SetpointEncoder("attitude", Target(), SCALE, attitude_lead_s=(1 / K_PX4, 1 / K_PX4))
    msg, _ = enc.encode(Command(4.0, (0.0, 0.0, 0.0), euler_d, (0.0, 0.0, 0.0), Diagnostics()),
                        euler_rate_d_rad_s=rate_d)
    assert msg.type_mask == 3  # roll and pitch rates ignored (PX4 would), the yaw rate is used
    VEHICLE.handle(_wire(msg), "api")
    demand = VEHICLE.ap.setpoints.demand
    assert isinstance(demand, inner.AttitudeDemand)
    rate_sp = VEHICLE.inner.att.update(frames.euler_to_quat(euler_d), demand.q_nwu, demand.yaw_rate_ff_rad_s)
    want = frames.euler_rates_to_body_rates(euler_d, rate_d)
    assert rate_sp[0] == pytest.approx(want[0], abs=1e-5)
    assert rate_sp[1] == pytest.approx(want[1], abs=1e-5)
    assert abs(rate_sp[2] - want[2]) <= abs(math.sin(euler_d[0]) * rate_d[1]) + 1e-3


def test_without_a_lead_the_attitude_goes_bare_and_the_rates_are_ignored():
    """An encoder given neither a lead nor body rates sends the desired attitude itself,
    type_mask 7 (ArduPilot's body rates: tests/test_attitude_setpoints_ardupilot.py)."""
    enc = SetpointEncoder("attitude", Target(), SCALE)
    msg, _ = enc.encode(Command(4.0, (0.0, 0.0, 0.0), (0.1, -0.2, 0.3), (0.0, 0.0, 0.0), Diagnostics()),
                        euler_rate_d_rad_s=(0.5, 0.5, 0.5))
    assert msg.type_mask == 7
    assert frames.quat_to_euler(tuple(msg.q)) == pytest.approx((0.1, 0.2, -0.3), abs=1e-9)


class _Params:
    def __init__(self, profile, served):
        self.profile, self.served = profile, served

    def param(self, name):
        return self.served.get(name)


def test_the_lead_comes_from_the_autopilots_gains_or_its_default_and_arducopter_has_none():
    said = []
    say = lambda text, level="info": said.append((level, text))  # noqa: E731
    assert attitude_lead(_Params(PX4, {"MC_ROLL_P": 5.0, "MC_PITCH_P": 8.0}), say) == (0.2, 0.125)
    assert attitude_lead(_Params(PX4, {}), say) == (1 / K_PX4, 1 / K_PX4)
    assert "PX4's default: not served" in said[-1][1]
    n = len(said)
    assert attitude_lead(_Params(ARDUPILOT, {}), say) is None  # it takes the body rates instead
    assert len(said) == n


def _amplitude(t, v, t0, t1):
    w = (t >= t0) & (t < t1)
    return float(np.ptp(v[w]) / 2)


def roll_error_by_thirds(log, duration_s: float) -> list[float]:
    """Half the peak-to-peak roll error (phi - phi_d) [rad] in each third of the flight: a
    growing oscillation shows as a last third above the middle one."""
    t, e = log["t"], log["phi"] - log["phi_d"]
    third = duration_s / 3
    return [_amplitude(t, e, k * third, (k + 1) * third + 1e-9) for k in range(3)]


@pytest.mark.slow
def test_an_attitude_setpoint_flight_tracks_like_a_rate_flight_without_a_growing_oscillation(tmp_path):
    """absmc-ext, nominal, lockstep, 100 Hz, 20 s (steady window t >= 10 s). Measured: steady
    RMS 0.416 mm (rate setpoints: 0.368 mm; before the lead 52.3 mm); bound 1.2x, as the
    lockstep rate flights' (tests/test_fly_lockstep.py). The roll error phi - phi_d: amplitude
    0.090, 7.9e-5, 7.6e-5 rad over the three thirds of the trajectory (before: 0.16, 0.35,
    0.69 rad); the last third must not exceed the middle one by more than 1 mrad."""
    with vehicle_thread("nominal", lockstep=True) as server:
        res = fly(fly_config(server.ports["api"], tmp_path, controller="absmc-ext", scenario="nominal",
                             setpoint="attitude", rate_hz=100.0, duration_s=20.0))
    assert res.exit_code == 0, res.reason
    assert res.lockstep
    assert any("attitude setpoints led by their rate" in text for _, _, text in res.events)
    steady = res.metrics["steady_rms_error_m"]
    amps = roll_error_by_thirds(res.log, 20.0)
    print(f"\nattitude setpoints, absmc-ext nominal: steady RMS {1e3 * steady:.3f} mm; roll error "
          f"amplitude by thirds {', '.join(f'{a:.2g}' for a in amps)} rad")
    assert steady <= 1.2 * 0.416e-3, steady
    assert amps[2] <= amps[1] + 1e-3, amps
