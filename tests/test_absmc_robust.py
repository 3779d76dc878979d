"""absmc-robust (controllers/absmc_robust.py): absmc-bias with every adaptive law dead-zoned and
leaky (docs/paper.md, section 10):

    D(S) = sign(S) max(|S| - delta, 0)
    dc1_hat/dt = r (|D(S)| - sigma (c1_hat - c1_0))
    drho/dt    = -gamma S w - lambda_rho (rho - rho_0)
    db_hat/dt  = gamma_b S - lambda_b b_hat

What section 10's argument gives, checked here: each estimate's distance from its nominal value
is bounded by the leaky integral of its forcing (the ball the proof gives, intersected with the
projection box), whatever the disturbance, noise and drag; under noise c1_hat settles instead of
drifting to its bound as eq. 27 does; and the law is exactly the printed one.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import controllers
from controllers.absmc_robust import ABSMCRobust
from controllers.types import Reference, State
from quadlink.offline import engine
from quadlink.offline.scenarios import load_scenario
from quadlink.offline.simulate import simulate
from quadlink.sweep.sampling import make_flight
from quadlink.sweep.spec import load_spec

AXES = ("x", "y", "z", "phi", "theta", "psi")
G = controllers.AbsmcRobustGains()


class Recording(ABSMCRobust):
    """absmc-robust that keeps, per update, what the bound needs: dt, the estimates after the
    update, S, the measured regressors and whether adaptation acts at the next update."""

    def update(self, state, reference, dt):
        cmd = super().update(state, reference, dt)
        st = self.status
        w = (*state.vel_w_m_s, *(r * abs(r) for r in state.euler_rate_rad_s))
        adapting = any(v != 0.0 for v in st.c1_hat_dot + st.rho_dot + st.bias_dot) or \
            self._mem[controllers.absmc.B_ADAPT] != 0.0
        self.rec.append((dt, st.c1_hat, st.rho, st.bias, cmd.diag.sliding, w, adapting))
        return cmd


def _leaky_bound(rec, x0, lam, forcing, start):
    """The proof's bound on |x_k - x0|: B_{k+1} = (1 - lam dt) B_k + dt f_k while adapting,
    B_{k+1} = B_k while frozen (projection onto a box holding x0 only shrinks the distance)."""
    b = np.abs(start - x0)
    out = [b.copy()]
    for k in range(len(rec) - 1):
        dt_next = rec[k + 1][0]
        if rec[k][6]:
            b = (1.0 - lam * dt_next) * b + dt_next * forcing(rec[k])
        out.append(b.copy())
    return np.array(out)


def _dz(s):
    return np.maximum(np.abs(s) - np.array(G.deadzone_pos_m_s + G.deadzone_att_rad_s), 0.0)


# flights of the widened study (random disturbance, noise, drag, delay, rate, start), and its
# corner: the same flight with 1000x the attitude drag and position drag the law is told
SPEC = load_spec("robustness")
CASES = [(i, None) for i in (0, 1, 2)] + [(1, 1000.0)]


@pytest.mark.parametrize("flight_id, drag", CASES)
def test_every_estimate_stays_in_the_set_the_proof_gives(flight_id, drag):
    fl = make_flight(SPEC, SPEC.scenario(), flight_id)
    scn = fl.scenario
    if drag is not None:
        m = scn.model
        scn = dataclasses.replace(scn, true_vehicle=dataclasses.replace(
            scn.true_vehicle, kfx_n_s_m=m.kfx_n_s_m * drag, kfy_n_s_m=m.kfy_n_s_m * drag,
            kfz_n_s_m=m.kfz_n_s_m * drag, kax_nm_s2=m.kax_nm_s2 * drag,
            kay_nm_s2=m.kay_nm_s2 * drag, kaz_nm_s2=m.kaz_nm_s2 * drag))
    ctrl = Recording(scn.model, G, entry=True)
    ctrl.rec = []
    simulate("absmc-robust", scn, controller=ctrl, x0=fl.x0, duration_s=2.0, engine="python")
    rec = ctrl.rec
    assert len(rec) > 100
    c1 = np.array([r[1] for r in rec])
    rho = np.array([r[2] for r in rec])
    b = np.array([r[3] for r in rec])
    assert np.all(np.isfinite(c1)) and np.all(np.isfinite(rho)) and np.all(np.isfinite(b))
    c10 = np.array(G.c1_init_pos_m_s2 + G.c1_init_att_rad_s2)
    rho0 = np.array(ctrl._rho_0(G))
    r = np.array(G.r_pos_1_s2 + G.r_att_1_s2)
    sig = np.array(G.sigma_pos_s + G.sigma_att_s)
    gam = np.array(G.gamma_pos_1_m2 + G.gamma_att_s2_rad4)
    gb = np.array(G.gamma_b_pos_1_s2 + G.gamma_b_att_1_s2)
    lrho = np.array(G.leak_rho_pos_1_s + G.leak_rho_att_1_s)
    lb = np.array(G.leak_b_pos_1_s + G.leak_b_att_1_s)
    # c1_hat: never below c1_0 (leakage pulls down only towards it), within the leaky bound
    assert np.all(c1 >= c10 - 1e-12)
    bc1 = _leaky_bound(rec, c10, r * sig, lambda q: r * _dz(np.array(q[4])), c1[0])
    assert np.all(np.abs(c1 - c10) <= bc1 + 1e-9)
    brho = _leaky_bound(rec, rho0, lrho,
                        lambda q: gam * np.abs(np.array(q[4]) * np.array(q[5])), rho[0])
    assert np.all(np.abs(rho - rho0) <= brho + 1e-9)
    bb = _leaky_bound(rec, 0.0, lb, lambda q: gb * np.abs(np.array(q[4])), b[0])
    assert np.all(np.abs(b) <= bb + 1e-9)
    # and the projection box (the last guard)
    assert np.all(c1 <= np.array(G.c1_max_pos_m_s2 + G.c1_max_att_rad_s2) + 1e-12)
    lo = np.array((G.rho_min_pos_1_s,) * 3 + (G.rho_min_att_1_rad,) * 3)
    hi = np.array((G.rho_max_pos_1_s,) * 3 + (G.rho_max_att_1_rad,) * 3)
    assert np.all((rho >= lo - 1e-12) & (rho <= hi + 1e-12))
    assert np.all(np.abs(b) <= np.array(G.bias_max_pos_m_s2 + G.bias_max_att_rad_s2) + 1e-12)
    # the estimates moved: adapted, not frozen (the bias learns the disturbance within 2 s)
    assert np.max(np.abs(b[:, :3])) > 1e-3 and np.max(c1[:, :3] - c10[:3]) > 1e-4


@pytest.fixture(scope="module")
def long_noisy():
    """sensor_noise (100 Hz, 10 ms delay, noise, disturbance, unknown drag) for 300 s."""
    out = {}
    for n in ("absmc", "absmc-robust"):
        res = engine.fly(n, load_scenario("sensor_noise"), duration_s=300.0)
        out[n] = res, np.array([res.log[f"c1_{a}"] for a in AXES])
    return out


def test_under_noise_absmcs_gain_runs_to_its_bound_and_the_robust_gain_settles(long_noisy):
    """300 s of sensor_noise. absmc: c1_hat ends at its bound on x, y, z, roll and pitch (eq. 27
    only grows). absmc-robust: on roll and pitch its largest c1_hat stays below 0.8 of the bound
    (measured 0.76: 121.7 of 160 rad/s^2), it never falls below c1_0, and it wanders instead of
    drifting: on every axis its mean over the last 100 s is within 5 % of the mean over 100-200 s
    (measured at most 3.4 %, y; on position it peaks at 0.79-0.95 of its 1.8 m/s^2 bound)."""
    bound = np.array(G.c1_max_pos_m_s2 + G.c1_max_att_rad_s2)
    _, c1a = long_noisy["absmc"]
    _, c1r = long_noisy["absmc-robust"]
    ga = controllers.AbsmcGains()
    assert np.all(c1a[:5, -1] == np.array(ga.c1_max_pos_m_s2 + ga.c1_max_att_rad_s2)[:5])
    top = c1r.max(axis=1)
    assert np.all(top[3:5] <= 0.8 * bound[3:5]), top
    n = c1r.shape[1]
    mid, last = c1r[:, n // 3:2 * n // 3].mean(axis=1), c1r[:, 2 * n // 3:].mean(axis=1)
    assert np.all(np.abs(last - mid) <= 0.05 * mid), (mid, last)
    assert np.all(c1r >= np.array(G.c1_init_pos_m_s2 + G.c1_init_att_rad_s2)[:, None] - 1e-12)


def test_the_robust_law_tracks_like_absmc_bias_on_the_scenarios():
    """Steady RMS at most 1.5 x absmc-bias's on disturbed_unknown_drag, wind and sensor_noise
    (measured 6.63 vs 5.84, 3.00 vs 2.63, 8.51 vs 7.96 mm: 1.14, 1.14, 1.07 x), at most 1 mm on
    nominal (0.02) and within 2 mm of absmc-ext on unknown_drag (1.02 vs 0.36: no position drag
    estimate, the bias carries the drag)."""
    rms = {}
    for scn in ("nominal", "disturbed_unknown_drag", "wind", "sensor_noise", "unknown_drag"):
        for n in ("absmc-ext", "absmc-bias", "absmc-robust"):
            m = engine.fly(n, load_scenario(scn)).metrics
            assert not m["diverged"]
            rms[n, scn] = m["steady_rms_error_m"]
    for scn in ("disturbed_unknown_drag", "wind", "sensor_noise"):
        assert rms["absmc-robust", scn] <= 1.5 * rms["absmc-bias", scn], scn
    assert rms["absmc-robust", "nominal"] <= 1e-3
    assert rms["absmc-robust", "unknown_drag"] <= rms["absmc-ext", "unknown_drag"] + 2e-3


def test_the_laws_are_the_dead_zoned_leaky_ones():
    """By hand on x: at rest 0.05 m north of the reference and 1 m up, S_x = c0 e = 0.1 m/s
    (from 0.1 m, the third step's jump to 0.005 m saturated the rotors, which freezes adaptation).
    After one step the derivatives are r |D(S)| (c1_hat at c1_0), gamma_b S (b_hat at 0); after
    a second they include the leakage of the advanced estimates. A |S| inside the dead zone
    leaves c1_hat pure leakage, and the bias still learns (no dead zone on it)."""
    c = controllers.make_controller("absmc-robust", controllers.ModelParams(), G)
    s = State((0.05, 0.0, 1.0), (0.0,) * 3, (0.0,) * 3, (0.0,) * 3)
    ref = Reference((0.0, 0.0, 1.0))
    c.update(s, ref, 1e-3)
    sx = G.c0_pos_1_s[0] * 0.05
    want = G.r_pos_1_s2[0] * (sx - G.deadzone_pos_m_s[0])
    st = c.status
    assert st.c1_hat_dot[0] == pytest.approx(want, rel=1e-12)
    assert st.bias_dot[0] == pytest.approx(G.gamma_b_pos_1_s2[0] * sx, rel=1e-12)
    c.update(s, ref, 1e-3)
    c1, b = c.c1_hat[0], c.bias[0]
    assert c1 == pytest.approx(G.c1_init_pos_m_s2[0] + 1e-3 * want, rel=1e-12)
    assert b == pytest.approx(1e-3 * G.gamma_b_pos_1_s2[0] * sx, rel=1e-12)
    st = c.status
    want2 = G.r_pos_1_s2[0] * (sx - G.deadzone_pos_m_s[0] - G.sigma_pos_s[0] * (c1 - G.c1_init_pos_m_s2[0]))
    assert st.c1_hat_dot[0] == pytest.approx(want2, rel=1e-12)
    assert st.bias_dot[0] == pytest.approx(G.gamma_b_pos_1_s2[0] * sx - G.leak_b_pos_1_s[0] * b, rel=1e-12)
    cmd = c.update(State((0.005, 0.0, 1.0), (0.0,) * 3, (0.0,) * 3, (0.0,) * 3), ref, 1e-3)  # |S| 0.01
    assert not cmd.diag.saturated  # (adaptation would be frozen)
    c1, b = c.c1_hat[0], c.bias[0]
    st = c.status
    assert st.c1_hat_dot[0] == pytest.approx(-G.r_pos_1_s2[0] * G.sigma_pos_s[0] * (c1 - G.c1_init_pos_m_s2[0]), rel=1e-9)
    assert st.bias_dot[0] == pytest.approx(G.gamma_b_pos_1_s2[0] * 0.01 - G.leak_b_pos_1_s[0] * b, rel=1e-9)


def test_the_attitude_drag_estimate_leaks_to_the_models_value():
    """Roll at 1 rad/s on the reference attitude's rate: drho/dt = -gamma S w - lambda (rho -
    rho_0) with w = 1 rad^2/s^2, S = 1 rad/s -- and rho_0 is the model's ka / I."""
    m = controllers.ModelParams()
    c = controllers.make_controller("absmc-robust", m, G)
    rho0 = m.drag_over_inertia()[0]
    s = State((0.0, 0.0, 1.0), (0.0,) * 3, (0.0,) * 3, (1.0, 0.0, 0.0))
    c.update(s, Reference((0.0, 0.0, 1.0)), 1e-3)
    st = c.status
    assert c.rho[3] == pytest.approx(rho0, rel=1e-12)
    sf = st.rho_dot[3] / -G.gamma_att_s2_rad4[0]  # S_phi w_phi, with rho at rho_0
    assert sf == pytest.approx(1.0, rel=0.05)  # S_phi = dphi - dphi_d ~ 1 (filter at rest)


def test_gains_that_would_overshoot_in_one_step_are_refused():
    with pytest.raises(ValueError, match="r x sigma"):
        controllers.AbsmcRobustGains(sigma_pos_s=(100.0, 0.01, 0.01))
    with pytest.raises(ValueError, match="deadzone_att_rad_s"):
        controllers.AbsmcRobustGains(deadzone_att_rad_s=(0.1, -0.1, 0.1))
    with pytest.raises(ValueError, match="leak_b_pos_1_s must be at most"):
        controllers.AbsmcRobustGains(leak_b_pos_1_s=(1e3, 0.0, 0.0))
