"""quadlink.companion.predict: latency compensation (the state predicted to when a setpoint acts)."""
from __future__ import annotations

import math
import random

import pytest

from controllers.params import ModelParams
from controllers.types import Command, Diagnostics, State
from quadlink.base import frames
from quadlink.companion.mission import Target
from quadlink.companion.offboard import SetpointEncoder, ThrustScale
from quadlink.companion.predict import ClockOffset, RoundTrip, predict_state

M = ModelParams()
HOVER = M.mass_kg * M.g_m_s2


def reference_model(state, rate0, rate_cmd, thrust, horizon, tau, n=4000):
    """The paper's translational model plus a first-order rate lag, RK4 on a fine grid: an
    independent integration to hold predict_state against."""
    kf = (M.kfx_n_s_m / M.mass_kg, M.kfy_n_s_m / M.mass_kg, M.kfz_n_s_m / M.mass_kg)

    def f(y):
        x, v, e, w = y[0:3], y[3:6], y[6:9], y[9:12]
        phi, th, psi = e
        b = (math.cos(psi) * math.sin(th) * math.cos(phi) + math.sin(psi) * math.sin(phi),
             math.sin(psi) * math.sin(th) * math.cos(phi) - math.cos(psi) * math.sin(phi),
             math.cos(th) * math.cos(phi))
        a = [thrust / M.mass_kg * b[i] - kf[i] * v[i] for i in range(3)]
        a[2] -= M.g_m_s2
        de = frames.body_rates_to_euler_rates(e, w)
        dw = [(rate_cmd[i] - w[i]) / tau for i in range(3)]
        return list(v) + a + list(de) + dw

    y = list(state.pos_w_m) + list(state.vel_w_m_s) + list(state.euler_rad) + list(rate0)
    h = horizon / n
    for _ in range(n):
        k1 = f(y)
        k2 = f([a + 0.5 * h * b for a, b in zip(y, k1)])
        k3 = f([a + 0.5 * h * b for a, b in zip(y, k2)])
        k4 = f([a + h * b for a, b in zip(y, k3)])
        y = [a + h / 6 * (b + 2 * c + 2 * d + e) for a, b, c, d, e in zip(y, k1, k2, k3, k4)]
    return y


def test_zero_horizon_is_the_measured_state():
    s = State((1, 2, 3), (0.1, 0.2, 0.3), (0.1, -0.1, 0.5), (0.0, 0.0, 0.0))
    assert predict_state(s, (0, 0, 0), (1, 1, 1), HOVER, 0.0, M) is s


def test_hover_stays_and_free_fall_falls():
    s = State((0, 0, 2), (0, 0, 0), (0, 0, 0.3), (0, 0, 0))
    h = predict_state(s, (0, 0, 0), (0, 0, 0), HOVER, 0.05, M)
    assert h.pos_w_m == pytest.approx((0, 0, 2), abs=1e-12) and h.euler_rad == pytest.approx((0, 0, 0.3))
    f = predict_state(s, (0, 0, 0), (0, 0, 0), 0.0, 0.05, M)
    assert f.pos_w_m[2] == pytest.approx(2 - 0.5 * M.g_m_s2 * 0.05 ** 2, rel=1e-3)
    assert f.vel_w_m_s[2] == pytest.approx(-M.g_m_s2 * 0.05, rel=1e-3)


@pytest.mark.parametrize("seed", range(6))
def test_prediction_matches_the_rigid_body_model(seed):
    rnd = random.Random(seed)
    e = (rnd.uniform(-0.4, 0.4), rnd.uniform(-0.4, 0.4), rnd.uniform(-3, 3))
    w0 = tuple(rnd.uniform(-2, 2) for _ in range(3))
    wc = tuple(rnd.uniform(-4, 4) for _ in range(3))
    s = State(tuple(rnd.uniform(-1, 1) for _ in range(3)), tuple(rnd.uniform(-2, 2) for _ in range(3)),
              e, frames.body_rates_to_euler_rates(e, w0))
    thrust = HOVER * rnd.uniform(0.6, 1.5)
    horizon, tau = 0.06, 0.02
    p = predict_state(s, w0, wc, thrust, horizon, M, rate_tau_s=tau)
    y = reference_model(s, w0, wc, thrust, horizon, tau)
    # Euler steps of 5 ms against RK4: worst over the six seeds 7.9e-5 m, 4.5e-3 m/s, 9.7e-4 rad,
    # 2.7e-3 rad/s
    assert p.pos_w_m == pytest.approx(y[0:3], abs=2e-4)
    assert p.vel_w_m_s == pytest.approx(y[3:6], abs=5e-3)
    assert p.euler_rad == pytest.approx(y[6:9], abs=2e-3)
    assert p.euler_rate_rad_s == pytest.approx(frames.body_rates_to_euler_rates(y[6:9], y[9:12]), abs=5e-3)
    # and the prediction moves the attitude by what the rates imply (not a no-op)
    assert max(abs(a - b) for a, b in zip(p.euler_rad, e)) > 0.02


def test_clock_offset_age_and_uplink_excess():
    rnd = random.Random(1)
    co = ClockOffset(window_s=2.0)
    offset = 100.0  # companion clock - vehicle clock
    t = 0.0
    assert not co.ready and co.age(1.0, 2.0) == 0.0
    for _ in range(300):
        t += 0.01
        delay = rnd.uniform(0.010, 0.030)
        co.add(t + offset + delay, t)
    assert co.ready
    # age is measured beyond the fastest trip (~10 ms): a sample taken at t, now t + 50 ms
    assert co.age(t, t + offset + 0.050) == pytest.approx(0.040, abs=1.5e-3)
    assert co.uplink_excess_s == pytest.approx(0.010, abs=2e-3)
    co.add(t + offset + 0.5, 0.0)  # the vehicle rebooted: its clock restarts
    assert co.age(0.0, t + offset + 0.5) == 0.0


def test_round_trip_keeps_the_fastest_in_its_window():
    rt = RoundTrip(window_s=1.0)
    assert rt.fastest_s == 0.0
    for i, r in enumerate((0.03, 0.021, 0.05, -1.0, 5.0)):
        rt.add(0.1 * i, r)
    assert rt.fastest_s == 0.021 and rt.count == 3
    rt.add(5.0, 0.04)
    assert rt.fastest_s == 0.04


def test_rate_setpoints_are_limited_to_the_autopilots_limit_and_counted():
    scale = ThrustScale(M.thrust_max_n, HOVER / M.thrust_max_n)
    enc = SetpointEncoder("rates", Target(), scale)
    enc.rate_limit_rad_s = 10.0
    msg, vals = enc.encode(Command(HOVER, (0, 0, 0), (0, 0, 0), (12.0, -3.0, -20.0), Diagnostics()))
    assert (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate) == pytest.approx((10.0, 3.0, 10.0))
    assert enc.rate_saturations == 1
    enc.encode(Command(HOVER, (0, 0, 0), (0, 0, 0), (9.0, 0.0, 0.0), Diagnostics()))
    assert enc.rate_saturations == 1
