"""absmc-robust (controllers/absmc_robust.py): the extended ABSMC with eq. 27 replaced by the
sigma-modified, dead-zoned gain law dc1_hat/dt = r (D(|S|) - sigma (c1_hat - c1_0)),
D(s) = max(s - delta, 0) (docs/paper.md, section 10).

What the modification gives (section 10's argument): under noise c1_hat settles near
c1_0 + mean D(|S|) / sigma instead of drifting to its projection bound, as eq. 27 does; what
it gives up: the adaptive gain no longer grows to whatever the disturbance asks, so tracking
under a disturbance is somewhat worse, and at the reference with no disturbance nothing is lost.
"""
from __future__ import annotations

import numpy as np
import pytest

import controllers
from controllers.types import Reference, State
from quadlink.offline import engine
from quadlink.offline.scenarios import load_scenario

AXES = ("x", "y", "z", "phi", "theta", "psi")


def _c1(name, scenario, duration_s=None):
    res = engine.fly(name, load_scenario(scenario), duration_s=duration_s)
    return res, np.array([res.log[f"c1_{a}"] for a in AXES])


@pytest.fixture(scope="module")
def long_noisy():
    """sensor_noise (100 Hz, 10 ms delay, noise, disturbance, unknown drag) for 300 s."""
    return {n: _c1(n, "sensor_noise", 300.0) for n in ("absmc", "absmc-robust")}


def test_under_noise_absmcs_gain_runs_to_its_bound_and_the_robust_gain_settles(long_noisy):
    """300 s of sensor_noise. absmc: c1_hat ends at its bound on x, y, z, roll and pitch
    (measured 4, 4, 4, 40, 40; eq. 27 only grows). absmc-robust: its largest c1_hat over the
    flight is at most 0.65 of the bound on position (measured 0.55, 0.50, 0.39: 2.21, 1.99,
    1.55 m/s^2) and 0.85 on roll and pitch (measured 0.80, 0.81: 32.0, 32.3 rad/s^2), and it has
    settled: its maximum over the last 100 s is within 3 % of that over 100-200 s (measured
    within 1.2 %), while absmc's last 100 s sit at the bound."""
    g = controllers.AbsmcRobustGains()
    bound = np.array(g.c1_max_pos_m_s2 + g.c1_max_att_rad_s2)
    _, c1a = long_noisy["absmc"]
    _, c1r = long_noisy["absmc-robust"]
    assert np.all(c1a[:5, -1] == bound[:5]), c1a[:, -1]
    top = c1r.max(axis=1)
    assert np.all(top[:3] <= 0.65 * bound[:3]), top
    assert np.all(top[3:5] <= 0.85 * bound[3:5]), top
    n = c1r.shape[1]
    mid, last = c1r[:, n // 3:2 * n // 3].max(axis=1), c1r[:, 2 * n // 3:].max(axis=1)
    assert np.all(last <= 1.03 * mid), (mid, last)
    assert np.all(c1r >= np.array(g.c1_init_pos_m_s2 + g.c1_init_att_rad_s2)[:, None] - 1e-12)


def test_the_robust_law_tracks_like_absmc_at_nominal_and_close_under_disturbance():
    """nominal: steady RMS at most 2 x absmc's (measured 0.33 vs 0.33 mm); disturbed: at most
    1.5 x (measured 32.2 vs 26.4 mm: the price of not letting c1_hat run up); and C3's
    unknown drag is still learnt (0.39 mm, absmc-ext 0.36; at most 2 x absmc-ext's)."""
    rms = {}
    for scn in ("nominal", "disturbed", "unknown_drag"):
        for n in ("absmc", "absmc-ext", "absmc-robust"):
            m = engine.fly(n, load_scenario(scn)).metrics
            assert not m["diverged"]
            rms[n, scn] = m["steady_rms_error_m"]
    assert rms["absmc-robust", "nominal"] <= 2.0 * rms["absmc", "nominal"]
    assert rms["absmc-robust", "disturbed"] <= 1.5 * rms["absmc", "disturbed"]
    assert rms["absmc-robust", "unknown_drag"] <= 2.0 * rms["absmc-ext", "unknown_drag"]


def test_the_gain_law_is_the_sigma_modified_dead_zoned_one():
    """One axis by hand: at rest 0.1 m north of the reference, S_x = c0 e = 0.2 m/s, so
    dc1_hat/dt = r (0.2 - delta - sigma (c1_hat - c1_0)); after a step of dt it holds with the
    advanced c1_hat. A |S| inside the dead zone gives pure leakage."""
    g = controllers.AbsmcRobustGains()
    c = controllers.make_controller("absmc-robust", controllers.ModelParams(), g)
    s = State((0.1, 0.0, 1.0), (0.0,) * 3, (0.0,) * 3, (0.0,) * 3)
    ref = Reference((0.0, 0.0, 1.0))
    c.update(s, ref, 1e-3)
    sx = g.c0_pos_1_s[0] * 0.1
    want = g.r_pos_1_s2[0] * (sx - g.deadzone_pos_m_s[0])
    assert c.status.c1_hat_dot[0] == pytest.approx(want, rel=1e-12)
    c.update(s, ref, 1e-3)
    c1 = c.c1_hat[0]
    assert c1 == pytest.approx(g.c1_init_pos_m_s2[0] + 1e-3 * want, rel=1e-12)
    want2 = g.r_pos_1_s2[0] * (sx - g.deadzone_pos_m_s[0] - g.sigma_pos_s[0] * (c1 - g.c1_init_pos_m_s2[0]))
    assert c.status.c1_hat_dot[0] == pytest.approx(want2, rel=1e-12)
    c.update(State((0.005, 0.0, 1.0), (0.0,) * 3, (0.0,) * 3, (0.0,) * 3), ref, 1e-3)  # |S| 0.01
    c1 = c.c1_hat[0]
    leak = -g.r_pos_1_s2[0] * g.sigma_pos_s[0] * (c1 - g.c1_init_pos_m_s2[0])
    assert c.status.c1_hat_dot[0] == pytest.approx(leak, rel=1e-9)


def test_gains_that_would_overshoot_zero_in_one_step_are_refused():
    with pytest.raises(ValueError, match="r x sigma"):
        controllers.AbsmcRobustGains(sigma_pos_s=(100.0, 0.01, 0.01))
    with pytest.raises(ValueError, match="deadzone_att_rad_s"):
        controllers.AbsmcRobustGains(deadzone_att_rad_s=(0.1, -0.1, 0.1))
