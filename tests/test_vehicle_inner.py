"""The vehicle's PX4-style inner loops on the paper's physics (no network): convergence from a
grid of start states, sign conventions, and the glue's safety behaviour."""
import itertools
import math

import pytest

from quadlink.base import frames
from sim_bridge import inner
from sim_bridge.params import VehicleParams
from sim_bridge.physics import Physics

P = VehicleParams()


def loops():
    return inner.InnerLoops(P.mass_kg, P.g_m_s2, P.kp_n_s2, P.cd_nm_s2, P.arm_m, P.rotor_speed_max_rad_s)


def fly(ph, il, demand, seconds):
    for k in range(int(round(seconds * 1000))):
        if k % 4 == 0:
            thrust, m = il.update(ph.x, demand, 0.004, ph.landed, ph.saturated)
            ph.set_command(thrust, *m)
        ph.step()
    return ph.x


def hovering(z=5.0, **kw):
    x0 = [0.0] * 12
    x0[2] = z
    for k, v in kw.items():
        x0[frames_index[k]] = v
    return Physics(P, x0=tuple(x0))


frames_index = {"x": 0, "y": 1, "z": 2, "vx": 3, "vy": 4, "vz": 5, "phi": 6, "theta": 7, "psi": 8,
                "dphi": 9, "dtheta": 10, "dpsi": 11}


@pytest.mark.parametrize("phi, theta, psi", list(itertools.product((-0.6, 0.0, 0.6), (-0.5, 0.3), (-2.5, 0.0, 2.0))))
def test_attitude_loop_levels_the_vehicle_from_a_grid_of_attitudes(phi, theta, psi):
    ph = hovering(z=20.0, phi=phi, theta=theta, psi=psi, dphi=0.5, dpsi=-0.3)
    il = loops()
    target = frames.euler_to_quat((0.0, 0.0, 0.5))
    x = fly(ph, il, inner.AttitudeDemand(target, il.hover_thrust), 1.5)
    assert ph.crash is None
    assert abs(x[6]) < 0.01 and abs(x[7]) < 0.01  # thrust axis first (reduced attitude)
    x = fly(ph, il, inner.AttitudeDemand(target, il.hover_thrust), 3.0)
    # yaw: PX4's structure leaves a slow integrator tail after a large yaw error
    assert abs(frames.wrap_pi(x[8] - 0.5)) < 0.06
    assert max(abs(v) for v in x[9:12]) < 0.03


@pytest.mark.parametrize("dx, dy, dz", [(3.0, 0.0, 0.0), (0.0, -4.0, 2.0), (-2.0, 2.0, -2.0), (1.0, 1.0, 0.0)])
def test_position_loop_holds_a_point_from_offsets(dx, dy, dz):
    ph = hovering(z=5.0, vx=1.0, vy=-0.5)
    il = loops()
    x = fly(ph, il, inner.PositionDemand(pos_nwu_m=(dx, dy, 5.0 + dz), yaw_rad=0.3), 12.0)
    assert ph.crash is None
    assert math.dist(x[:3], (dx, dy, 5.0 + dz)) < 0.05
    assert math.hypot(x[3], x[4]) < 0.05 and abs(x[8] - 0.3) < 0.01


def test_rate_loop_tracks_flu_rate_steps():
    ph = hovering(z=20.0)
    il = loops()
    for rate in ((1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, 0.8)):
        ph = hovering(z=20.0)
        il.reset()
        x = fly(ph, il, inner.RateDemand(rate, il.hover_thrust), 0.3)
        body = frames.euler_rates_to_body_rates(x[6:9], x[9:12])
        assert body == pytest.approx(rate, abs=0.1), (rate, body)


def test_torque_demand_is_applied_as_normalized_flu_moments():
    il = loops()
    thrust, m = il.update((0.0,) * 12, inner.TorqueDemand((0.1, -0.2, 0.3), 0.5), 0.004, False, False)
    w2 = P.rotor_speed_max_rad_s ** 2
    assert thrust == pytest.approx(0.5 * 4 * P.kp_n_s2 * w2)
    assert m == pytest.approx((0.1 * P.kp_n_s2 * P.arm_m * w2, -0.2 * P.kp_n_s2 * P.arm_m * w2, 0.3 * 2 * P.cd_nm_s2 * w2))


def test_hover_thrust_matches_mpc_thr_hover():
    il = loops()
    assert il.hover_thrust == pytest.approx(P.mass_kg * P.g_m_s2 / (4 * P.kp_n_s2 * P.rotor_speed_max_rad_s ** 2))
    ph = hovering(z=5.0)
    x = fly(ph, il, inner.RateDemand((0.0, 0.0, 0.0), il.hover_thrust), 1.0)
    assert abs(x[5]) < 0.01  # neither climbs nor sinks


def test_non_finite_output_falls_back_and_is_counted():
    il = loops()
    il.update((0.0,) * 12, inner.RateDemand((0.0, 0.0, 0.0), 0.3), 0.004, False, False)
    thrust, m = il.update((0.0,) * 12, inner.RateDemand((float("nan"), 0.0, 0.0), 0.3), 0.004, False, False)
    assert il.nonfinite_outputs == 1 and m == (0.0, 0.0, 0.0) and math.isfinite(thrust)


def test_integrators_reset_while_landed():
    il = loops()
    for _ in range(100):
        il.update((0.0,) * 12, inner.RateDemand((1.0, 0.0, 0.0), 0.1), 0.004, False, False)
    assert il.rate.integral[0] > 0.0
    il.update((0.0,) * 12, inner.RateDemand((1.0, 0.0, 0.0), 0.1), 0.004, True, False)
    assert il.rate.integral == [0.0, 0.0, 0.0]


def test_quaternion_helpers():
    q = frames.euler_to_quat((0.3, -0.2, 1.1))
    r = inner.q_mul(q, inner.q_conj(q))
    assert r == pytest.approx((1.0, 0.0, 0.0, 0.0))
    assert inner.q_dcm_z(q) == pytest.approx(tuple(row[2] for row in frames.rotation_matrix((0.3, -0.2, 1.1))))
    bz = inner.q_dcm_z(q)
    q2 = inner.body_z_yaw_to_quat(bz, 1.1)
    assert inner.q_dcm_z(q2) == pytest.approx(bz)
    qa = inner.q_from_two_vectors((0.0, 0.0, 1.0), (0.0, 0.0, -1.0))
    assert inner.q_dcm_z(qa) == pytest.approx((0.0, 0.0, -1.0), abs=1e-9)
