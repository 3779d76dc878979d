"""The one frame module: NED/FRD <-> NWU/FLU, Euler rates <-> body rates, quaternions."""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from quadlink.base import frames

ang = st.floats(-math.pi + 1e-6, math.pi - 1e-6)
pitch = st.floats(-1.4, 1.4)
vec = st.tuples(*[st.floats(-1e3, 1e3)] * 3)


@given(vec)
def test_position_round_trips(v):
    assert frames.ned_to_nwu(frames.nwu_to_ned(v)) == v
    assert frames.frd_to_flu(frames.flu_to_frd(v)) == v


@settings(max_examples=300)
@given(ang, pitch, ang)
def test_euler_round_trip_and_rotation_agrees(phi, th, psi):
    e = (phi, th, psi)
    back = frames.euler_ned_to_nwu(frames.euler_nwu_to_ned(e))
    assert back[0] == pytest.approx(phi) and back[1] == pytest.approx(th)
    assert math.cos(back[2] - psi) == pytest.approx(1.0)
    # the sign-flip rule equals conjugation by a pi rotation about x
    flip = np.diag([1.0, -1.0, -1.0])
    r_nwu = np.array(frames.rotation_matrix(e))
    r_ned = np.array(frames.rotation_matrix(frames.euler_nwu_to_ned(e)))
    assert np.allclose(flip @ r_nwu @ flip, r_ned, atol=1e-9)


@settings(max_examples=300)
@given(ang, pitch, ang)
def test_quaternion_matches_rotation_matrix_and_round_trips(phi, th, psi):
    e = (phi, th, psi)
    w, x, y, z = frames.euler_to_quat(e)
    r_q = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                    [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                    [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    assert np.allclose(r_q, np.array(frames.rotation_matrix(e)), atol=1e-9)
    back = frames.quat_to_euler(frames.euler_to_quat(e))
    assert back == pytest.approx(e, abs=1e-7)
    # NWU quaternion -> NED quaternion agrees with converting the Euler angles
    q_ned = frames.quat_nwu_to_ned(frames.euler_to_quat(e))
    e_ned = frames.quat_to_euler(q_ned)
    ref = frames.euler_nwu_to_ned(e)
    assert e_ned[:2] == pytest.approx(ref[:2], abs=1e-7)
    assert math.cos(e_ned[2] - ref[2]) == pytest.approx(1.0)


@settings(max_examples=300)
@given(ang, pitch, ang, vec)
def test_body_rate_round_trip_and_frame_flip(phi, th, psi, rates):
    e = (phi, th, psi)
    eta_dot = tuple(r / 1e3 for r in rates)
    w = frames.euler_rates_to_body_rates(e, eta_dot)
    assert frames.body_rates_to_euler_rates(e, w) == pytest.approx(eta_dot, abs=1e-9)
    # Euler rates in NED map to FRD body rates the same way
    e_ned = frames.euler_nwu_to_ned(e)
    eta_dot_ned = (eta_dot[0], -eta_dot[1], -eta_dot[2])
    assert frames.euler_rates_to_body_rates(e_ned, eta_dot_ned) == pytest.approx(frames.flu_to_frd(w), abs=1e-9)


def test_positive_frd_pitch_rate_is_nose_up_and_yaw_rate_is_clockwise():
    # FRD q > 0: nose up, i.e. NED pitch increases, i.e. NWU theta decreases
    eta_dot = frames.body_rates_to_euler_rates((0.0, 0.0, 0.0), frames.frd_to_flu((0.0, 1.0, 0.0)))
    assert eta_dot[1] < 0.0
    # FRD r > 0: clockwise from above, NED yaw increases, NWU psi decreases
    eta_dot = frames.body_rates_to_euler_rates((0.0, 0.0, 0.0), frames.frd_to_flu((0.0, 0.0, 1.0)))
    assert eta_dot[2] < 0.0


def test_wrap_pi():
    assert frames.wrap_pi(3 * math.pi) == pytest.approx(-math.pi)
    assert frames.wrap_pi(0.5) == 0.5
    with pytest.raises(ValueError):
        frames.quat_to_euler((0.0, 0.0, 0.0, 0.0))


@given(st.floats(-5000.0, 5000.0), st.floats(-5000.0, 5000.0), st.floats(-100.0, 100.0),
       st.floats(-80.0, 80.0), st.floats(-179.0, 179.0))
def test_global_position_round_trips_through_local_ned(north, east, down, lat0, lon0):
    """The map projection (PX4's, the vehicle's encoding and the ground truth's decoding):
    a point north/east/down of home comes back where it was, to well under a millimetre."""
    home = (lat0, lon0, 488.0)
    lat, lon = frames.local_to_global(north, east, lat0, lon0)
    n, e, d = frames.global_to_ned(lat, lon, home[2] - down, home)
    assert (n, e, d) == pytest.approx((north, east, down), abs=1e-6)
