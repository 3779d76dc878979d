"""l1-se3 (controllers/l1_se3.py): L1 adaptive augmentation of the geometric controller.

What L1 theory states and these tests measure: the adaptation is fast and wide-band (sigma_h is
rebuilt every sample from the prediction error), and the low-pass filter C(s) = omega / (s +
omega) decides what of it reaches the control, so the adaptive part of the control carries
sigma_h's content above the bandwidth only attenuated by C's roll-off; and with the filter in
place the augmentation removes a constant unknown disturbance the baseline cannot.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import controllers
from controllers.types import Reference, State
from sim_bridge.disturbances import Constant
from sim_bridge.params import VehicleParams
from sim_bridge.physics import Physics

MODEL = controllers.ModelParams()
HOVER = Reference((0.0, 0.0, 1.0))


def _hover_flight(disturbance, *, duration_s, control_hz, noise=None, seed=7, gains=None):
    """l1-se3 holding hover at (0, 0, 1) from there (physics 1 kHz), measurements with optional
    Gaussian noise (pos, vel, angle, rate sigmas). Returns (sigma_h, u_ad) per control tick."""
    c = controllers.make_controller("l1-se3", MODEL, gains)
    phys = Physics(VehicleParams(), disturbance, dt_s=1e-3, x0=(0.0, 0.0, 1.0) + (0.0,) * 9)
    every = round(1000 / control_hz)
    rng = np.random.default_rng(seed)
    sig = np.repeat(noise, 3) if noise is not None else None
    sh, ua = [], []
    x = phys.x
    for k in range(round(duration_s * 1000)):
        if k % every == 0:
            x = np.array(phys.x)
            if sig is not None:
                x = x + rng.normal(0.0, 1.0, 12) * sig
            x = tuple(x.tolist())
            cmd = c.update(State(x[0:3], x[3:6], x[6:9], x[9:12]), HOVER, every * 1e-3)
            phys.set_command(cmd.thrust_n, *cmd.moment_b_nm)
            sh.append(c.sigma_hat)
            ua.append(c.adaptive_term)
        phys.step()
        assert phys.crash is None
    return np.array(sh), np.array(ua), x


def test_a_constant_disturbance_is_estimated_and_compensated():
    """Hover under d = (0.5, -0.4, 0.3) m/s^2, (0.5, -0.3, 0.1) rad/s^2 (1 kHz, no noise; the
    model's angular disturbance adds to the Euler-angle accelerations, so in body rates it is
    W(eta) d): after 3 s the adaptive term equals d within 2 % on every axis (measured: 0.99 d
    translational, the piecewise-constant estimate lagging by e^{-a Ts}; 0.04-0.3 % rotational)."""
    d = (0.5, -0.4, 0.3, 0.5, -0.3, 0.1)
    _, ua, x = _hover_flight(Constant(d), duration_s=3.0, control_hz=1000.0)
    phi, th = x[6], x[7]
    w = np.array([[1, 0, -math.sin(th)], [0, math.cos(phi), math.sin(phi) * math.cos(th)],
                  [0, -math.sin(phi), math.cos(phi) * math.cos(th)]])
    want = np.concatenate([d[:3], w @ np.array(d[3:])])
    assert np.allclose(ua[-1], want, rtol=0.02, atol=1e-4), (ua[-1], want)


@pytest.fixture(scope="module")
def noisy():
    """100 Hz control on measurements with sensor_noise's sigmas (5 mm, 2 cm/s, 0.2 deg,
    0.5 deg/s) under a constant disturbance, 40 s."""
    d = (0.5, -0.4, 0.0, 0.3, 0.0, 0.0)
    return _hover_flight(Constant(d), duration_s=40.0, control_hz=100.0,
                         noise=(0.005, 0.02, math.radians(0.2), math.radians(0.5)))[:2]


def _band_power(x, ts, f_lo_hz):
    x = x - x.mean()
    w = np.hanning(len(x))
    p = np.abs(np.fft.rfft(x * w)) ** 2
    f = np.fft.rfftfreq(len(x), ts)
    return p[f >= f_lo_hz].sum()


@pytest.mark.parametrize("k", [3.0, 10.0])
@pytest.mark.parametrize("axis", range(6), ids=["x", "y", "z", "p", "q", "r"])
def test_the_filter_bandwidth_bounds_the_adaptive_controls_high_frequencies(noisy, axis, k):
    """FFT of sigma_h and of the adaptive term u_ad over a noisy 40 s flight (100 Hz): above
    k omega, u_ad keeps at most |C(k omega)|^2 of sigma_h's power, |C|^2 the filter's gain as
    discretised (u_ad(k) = e u_ad(k-1) + (1 - e) sigma_h(k), e = exp(-omega Ts): |C|^2 = (1 -
    e)^2 / (1 - 2 e cos(Omega Ts) + e^2), falling up to the Nyquist frequency, so the band's
    largest gain is at its start; 1 / (1 + k^2) in continuous time), with 10 % for the window's
    leakage. Measured ratio / bound: translational (omega 4 rad/s) 0.008 (k = 3), 0.07 (k = 10);
    rotational (omega 5 rad/s) 0.012-0.016 and 0.11-0.13 (with omega 20 rad/s, where 10 omega is
    32 Hz, near Nyquist: 0.18 and 0.80). And the estimate itself is wide-band: sigma_h has
    98-100 % of its power above k omega (asserted 80 %): the adaptation does not filter, C
    does."""
    sh, ua = noisy
    g = controllers.L1Se3Gains()
    ts = 0.01
    omega = g.omega_pos_rad_s if axis < 3 else g.omega_att_rad_s
    e = math.exp(-omega * ts)
    c2 = (1 - e) ** 2 / (1 - 2 * e * math.cos(k * omega * ts) + e * e)
    assert c2 <= 1.5 / (1 + k * k)  # (the discrete filter is C(s)'s: close to its roll-off)
    f_lo = k * omega / (2 * math.pi)
    ps, pa = _band_power(sh[:, axis], ts, f_lo), _band_power(ua[:, axis], ts, f_lo)
    assert pa <= 1.1 * c2 * ps, (pa / ps, c2)
    assert ps >= 0.8 * _band_power(sh[:, axis], ts, 0.0)


def test_a_wider_filter_passes_more_of_the_same_noise():
    """The same noisy flight with omega_pos doubled: u_ad's power above 5 Hz grows about
    fourfold (|C|^2 ~ omega^2 far above omega): measured 3.99 on each axis, asserted 3-5."""
    base = controllers.L1Se3Gains()
    noise = (0.005, 0.02, math.radians(0.2), math.radians(0.5))
    d = Constant((0.5, -0.4, 0.0, 0.0, 0.0, 0.0))
    _, ua1, _ = _hover_flight(d, duration_s=20.0, control_hz=100.0, noise=noise)
    wide = dataclasses.replace(base, omega_pos_rad_s=2 * base.omega_pos_rad_s)
    _, ua2, _ = _hover_flight(d, duration_s=20.0, control_hz=100.0, noise=noise, gains=wide)
    for axis in range(3):
        r = _band_power(ua2[:, axis], 0.01, 5.0) / _band_power(ua1[:, axis], 0.01, 5.0)
        assert 3.0 <= r <= 5.0, (axis, r)


@pytest.mark.parametrize("scenario", ["disturbed", "unknown_drag"])
def test_l1_se3_beats_se3_under_a_constant_unknown_disturbance(scenario):
    """disturbed (its constant part 0.5, -0.4 m/s^2) and unknown_drag (450x the drag the law
    is told): l1-se3's steady RMS at most 0.3 x se3's (measured 6.87 vs 71.87 mm, 0.096 x; 3.77
    vs 24.97 mm, 0.15 x); on nominal, where nothing is unknown, no worse than se3 by 10 %
    (0.56 vs 0.55 mm)."""
    from quadlink.offline.scenarios import load_scenario
    from quadlink.offline.simulate import simulate
    scn = load_scenario(scenario)
    l1, se3 = (simulate(n, scn).metrics for n in ("l1-se3", "se3"))
    assert not l1["diverged"] and l1["steady_rms_error_m"] <= 0.3 * se3["steady_rms_error_m"]
    if scenario == "disturbed":
        nom = load_scenario("nominal")
        a, b = (simulate(n, nom).metrics["steady_rms_error_m"] for n in ("l1-se3", "se3"))
        assert a <= 1.1 * b
