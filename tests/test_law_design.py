"""Each law's design, checked independently of its code, multi-step and in closed loop.

Every law is flown by the compiled engine on the ideal model (the `nominal` scenario: no
disturbance, no noise, the law told the truth) from a start in the air off the helix, so that
every axis has a transient to correct, at 1 kHz and again at 2 kHz (physics and control). Along
the logged trajectory the test computes, from the state, the reference and the gains only, the
quantities each design prescribes, with the definitions written here from docs/paper.md (no
helper of the laws is called), their time derivatives by finite differences, and checks:

- backstepping (BSC, eqs. 14-16, 19, 23): z = e_dot + a0 e obeys z_dot = -a1 z - e, i.e.
  e'' + (a0 + a1) e' + (1 + a0 a1) e = 0;
- sliding mode (ABSMC family, eqs. 26-32): the reaching law S_dot = -e - c1_hat tanh(S/eps)
  + (rho - k) w - b_hat, with S = c0 e + e_dot;
- the adaptive laws (eqs. 27, 33, 38; the bias law of docs/paper.md section 9): each
  estimate moves at r |S|, -gamma S w, +gamma_b S, and the Lyapunov function
  V = e^2/2 + S^2/2 + c1_hat^2/2r + (rho - k)^2/2gamma + b_hat^2/2gamma_b has
  V_dot = -c0 e^2 + c1_hat (|S| - S tanh(S/eps)) [+ S Delta on position]: non-positive up to the
  boundary-layer term of tanh (at most 0.28 c1_hat eps) and, on position, the cascade term;
- the command filter (section 5.2): the logged desired angles obey x'' + 2 wn x' + wn^2 (x - r)
  = 0 with r the angles of eq. 20 computed here from the test's own virtual control;
- PID: its integrators settle where they cancel a constant disturbance, with no steady error.

The position layer acts through the attitude, so its error obeys the designed dynamics up to the
attitude-lag term Delta = (u1/m)(R(eta) - R(eta_r)) e3 (eta the vehicle's attitude, eta_r the
angles eq. 20 asks for, computed here): what is left is the thrust-magnitude law (eq. 10) on
the test's virtual control, and the filter check covers the direction.

Discretisation: the command is held over each control period (zero-order hold), so a forward
difference of the state's rates is the mean acceleration over the period; the desired angles
are smooth between ticks and are differenced on three-point stencils. Every residual is first
order in dt: measured at 1 kHz and at 2 kHz it halves (ratio 0.49-0.51), so a residual that is
not discretisation (a term missing from a law) fails the ratio check, and each is also bounded
at 1 kHz by about 3x its measured size (the figures are in each test's docstring).
"""
from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest

from controllers import REGISTRY, make_controller
from quadlink.base.trajectories import Hover
from quadlink.offline.engine import fly
from quadlink.offline.scenarios import load_scenario

NOMINAL = load_scenario("nominal")
TRUTH = NOMINAL.true_vehicle
MODEL = NOMINAL.model  # the law is told the truth
# off the helix's start (1, 0, 1), tilted, yawed, at rest: every axis has a transient
X0 = (0.8, 0.15, 0.85, 0.0, 0.0, 0.0, 0.05, -0.04, 0.1, 0.0, 0.0, 0.0)
DURATION_S = 4.0
SKIP_S = 0.05  # the filter starts at rest on its first input: its first ticks are not smooth
RATES_HZ = (1000.0, 2000.0)
SHRINK = 0.6  # residual at dt/2 over residual at dt: first order gives 0.5 (measured 0.49-0.51)
G = TRUTH.g_m_s2
M = TRUTH.mass_kg
# the extended laws' drag estimates start away from the truth (the law is told other drag),
# so that their adaptation and its term in V have something to do; nothing else of these laws
# uses the drag they are told. Their projection bounds (departure 7) are widened so that no
# estimate reaches one here: inside the bounds the law is the designed one, and that is what
# is checked (the truth's kf/m, 0.0011 1/s, sits at the default lower bound 0).
OFF_DRAG = dict(kfx_n_s_m=0.05, kfy_n_s_m=0.05, kfz_n_s_m=0.05, kax_nm_s2=3e-3, kay_nm_s2=3e-3,
                kaz_nm_s2=3e-3)
WIDE = dict(rho_min_pos_1_s=-5.0, rho_max_pos_1_s=5.0, rho_min_att_1_rad=-20.0,
            rho_max_att_1_rad=20.0)
WIDE_BIAS = dict(bias_max_pos_m_s2=(10.0,) * 3, bias_max_att_rad_s2=(10.0,) * 3)
K_TRUE = (TRUTH.kfx_n_s_m / M, TRUTH.kfy_n_s_m / M, TRUTH.kfz_n_s_m / M,
          TRUTH.kax_nm_s2 / TRUTH.ixx_kg_m2, TRUTH.kay_nm_s2 / TRUTH.iyy_kg_m2,
          TRUTH.kaz_nm_s2 / TRUTH.izz_kg_m2)
ADAPTIVE = ("absmc", "absmc-ext", "absmc-bias")


def _wrap(a):
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def _thrust_axis(phi, th, psi):
    """R(eta) e3, the third column of eq. 1's ZYX rotation (eq. 8's thrust direction)."""
    return (np.cos(psi) * np.sin(th) * np.cos(phi) + np.sin(psi) * np.sin(phi),
            np.sin(psi) * np.sin(th) * np.cos(phi) - np.cos(psi) * np.sin(phi),
            np.cos(th) * np.cos(phi))


@functools.lru_cache(maxsize=None)
def flight(name: str, hz: float) -> dict:
    """One flight of `name` at `hz` (physics and control), and everything the checks need:
    per tick k, the errors, their derivatives and the design's terms, as numpy arrays over the
    ticks where every stencil is defined and t >= SKIP_S."""
    timing = dataclasses.replace(NOMINAL.timing, physics_rate_hz=hz, control_rate_hz=hz,
                                 duration_s=DURATION_S)
    scn = dataclasses.replace(NOMINAL, timing=timing)
    model = dataclasses.replace(MODEL, **OFF_DRAG) if name in ("absmc-ext", "absmc-bias") else MODEL
    gains = REGISTRY[name][1]()
    if name in ("absmc-ext", "absmc-bias"):
        gains = dataclasses.replace(gains, **WIDE, **(WIDE_BIAS if name == "absmc-bias" else {}))
    ctrl = make_controller(name, model, gains)
    res = fly(name, scn, controller=ctrl, x0=X0)
    assert res.metrics["crash"] is None
    L = res.log
    n = len(L["t"])
    dt = 1.0 / hz
    traj = scn.trajectory
    refs = [traj.sample(t) for t in (*L["t"], L["t"][-1] + dt)]
    pd = np.array([r.pos_w_m for r in refs])
    vd = np.array([r.vel_w_m_s for r in refs])
    ad = np.array([r.acc_w_m_s2 for r in refs])
    yaw = np.array([(r.yaw_rad, r.yaw_rate_rad_s, r.yaw_acc_rad_s2) for r in refs])
    k = np.arange(2, n - 2)  # ticks with k-2 .. k+2 logged
    k = k[L["t"][k] >= SKIP_S]
    nxt = k + 1
    out = dict(name=name, gains=gains, dt=dt, t=L["t"][k], sat=L["saturated"][k],
               u1=L["thrust_n"][k])
    pos = np.array([L["x"], L["y"], L["z"]])
    vel = np.array([L["vx"], L["vy"], L["vz"]])
    eul = np.array([L["phi"], L["theta"], L["psi"]])
    rate = np.array([L["phi_dot"], L["theta_dot"], L["psi_dot"]])
    adaptive = name in ADAPTIVE
    if adaptive:
        c1 = np.array([L[f"c1_{a}"] for a in ("x", "y", "z", "phi", "theta", "psi")])
        rho = np.array([L[f"rho_{a}"] for a in ("x", "y", "z", "phi", "theta", "psi")])
        if name == "absmc":  # not estimated: the drag the law is told
            rho = np.array(K_TRUE)[:, None] * np.ones(n)
        bias = (np.array([L[f"bias_{a}"] for a in ("x", "y", "z", "phi", "theta", "psi")])
                if name == "absmc-bias" else np.zeros((6, n)))
        out.update(c1=c1[:, k], c1_next=c1[:, nxt], rho=rho[:, k], rho_next=rho[:, nxt],
                   bias=bias[:, k], bias_next=bias[:, nxt])

    # attitude: the desired angles are the filter's, read at filter_read_at of the period
    # (1: its end, the paper's laws; absmc-bias 0.5). The log has the end-of-period value
    # x(t_k + dt); a quadratic through x(t_k), x(t_k + dt), x(t_k + 2 dt) gives x and its
    # derivatives at t_k + f dt (s = f - 1 from the middle point).
    s = getattr(gains, "filter_read_at", 1.0) - 1.0
    att = []
    for j, key in enumerate(("phi_d", "theta_d")):
        x = L[key]
        d1 = (x[k + 1] - x[k - 1]) / (2.0 * dt)
        d2 = (x[k + 1] - 2.0 * x[k] + x[k - 1]) / dt ** 2
        att.append((x[k] + s * dt * d1 + 0.5 * (s * dt) ** 2 * d2, d1 + s * dt * d2, d2))
    att.append((yaw[k, 0], yaw[k, 1], yaw[k, 2]))
    e_att = np.array([eul[j, k] - att[j][0] for j in range(3)])
    e_att[2] = _wrap(e_att[2])
    de_att = np.array([rate[j, k] - att[j][1] for j in range(3)])
    # forward difference: the held command acts over [t_k, t_k + dt]
    dde_att = np.array([(rate[j, nxt] - rate[j, k]) / dt - att[j][2] for j in range(3)])

    e_pos = pos[:, k] - pd[k].T
    de_pos = vel[:, k] - vd[k].T
    dde_pos = (vel[:, nxt] - vel[:, k]) / dt - (vd[nxt] - vd[k]).T / dt
    out.update(e=np.vstack([e_pos, e_att]), de=np.vstack([de_pos, de_att]),
               dde=np.vstack([dde_pos, dde_att]),
               w=np.vstack([vel[:, k], rate[:, k] * np.abs(rate[:, k])]))

    # the position layer's virtual control, eq. 19 (BSC) or eqs. 26, 28, 32 and section 9
    if name == "bsc":
        a0, a1 = np.array(gains.a0_pos_1_s)[:, None], np.array(gains.a1_pos_1_s)[:, None]
        v = (-e_pos - a0 * de_pos + ad[k].T - a1 * (de_pos + a0 * e_pos)
             + np.array(K_TRUE[:3])[:, None] * vel[:, k])
    else:
        c0 = np.array(gains.c0_pos_1_s)[:, None]
        eps = np.array(gains.eps_pos_m_s)[:, None]
        S = c0 * e_pos + de_pos
        v = (-e_pos - c0 * de_pos + ad[k].T - out["c1"][:3] * np.tanh(S / eps)
             + out["rho"][:3] * vel[:, k] - out["bias"][:3])
    lift = v[2] + G
    psid = yaw[k, 0]
    th_r = np.arctan((v[0] * np.cos(psid) + v[1] * np.sin(psid)) / lift)  # eq. 20
    phi_r = np.arctan(np.cos(th_r) * (v[0] * np.sin(psid) - v[1] * np.cos(psid)) / lift)
    n_act = np.array(_thrust_axis(eul[0, k], eul[1, k], eul[2, k]))
    n_req = np.array(_thrust_axis(phi_r, th_r, psid))
    out.update(v=v, lift=lift, tilt=np.arccos(np.cos(phi_r) * np.cos(th_r)), r_att=(phi_r, th_r),
               coupling=(out["u1"] / M) * (n_act - n_req))
    # the filter over period k: input r_k, from x(t_k) = log[k-1] to x(t_k + dt) = log[k];
    # its middle by a centred stencil over the neighbouring periods
    filt = []
    for j, key in enumerate(("phi_d", "theta_d")):
        x = L[key]
        xm = 0.5 * (x[k - 1] + x[k])
        x1 = (x[k] - x[k - 1]) / dt
        x2 = (x[k + 1] - x[k] - x[k - 1] + x[k - 2]) / (2.0 * dt ** 2)
        filt.append((xm, x1, x2, out["r_att"][j]))
    out["filter"] = filt
    return out


def _ideal(f):
    """The design holds only where no limit acts: nothing saturated, eq. 20 well inside its
    limits, and the estimates strictly inside their bounds (no projection)."""
    assert not f["sat"].any(), "a limit acted: the design's premise fails"
    assert f["lift"].min() > 0.5 * G and f["tilt"].max() < MODEL.tilt_max_rad
    g = f["gains"]
    if "c1" in f:
        hi = np.array(g.c1_max_pos_m_s2 + g.c1_max_att_rad_s2)[:, None]
        assert (f["c1"] > 0.0).all() and (f["c1_next"] < hi).all(), "c1_hat left (0, c1_max)"
    if f["name"] in ("absmc-ext", "absmc-bias"):
        lo = np.array((g.rho_min_pos_1_s,) * 3 + (g.rho_min_att_1_rad,) * 3)[:, None]
        hi = np.array((g.rho_max_pos_1_s,) * 3 + (g.rho_max_att_1_rad,) * 3)[:, None]
        assert ((f["rho_next"] > lo) & (f["rho_next"] < hi)).all(), "rho was projected"
    if f["name"] == "absmc-bias":
        bm = np.array(g.bias_max_pos_m_s2 + g.bias_max_att_rad_s2)[:, None]
        assert (np.abs(f["bias_next"]) < bm).all(), "b_hat was projected"


def _per_axis(name, fn):
    """Per axis, (max |fn(flight)| at 1 kHz, at 2 kHz); fn gives a (6, n) or (2, n) array."""
    out = []
    for hz in RATES_HZ:
        f = flight(name, hz)
        _ideal(f)
        out.append(np.max(np.abs(fn(f)), axis=1))
    return list(zip(*out))


def _assert_discretisation(per_axis, bounds, what, floor=1e-8):
    """Each axis: at most its group's bound at 1 kHz, and at 2 kHz at most SHRINK times that
    (plus a rounding floor): a residual that does not shrink with dt is a term the law lacks."""
    for axis, ((r1, r2), bound) in enumerate(zip(per_axis, bounds)):
        assert r1 <= bound, f"{what}, axis {axis}: residual {r1:.3g} above {bound:.3g} at 1 kHz"
        assert r2 <= SHRINK * r1 + floor, (f"{what}, axis {axis}: residual {r1:.3g} at 1 kHz, "
                                           f"{r2:.3g} at 2 kHz: not discretisation")


def _gain6(g, pos, att):
    return np.array(getattr(g, pos) + getattr(g, att))[:, None]


# (position, attitude) bounds on the designed-dynamics residuals at 1 kHz [m/s^2, rad/s^2]:
# about 3x the worst axis measured (bsc 9.5e-3 / 0.83, absmc 6.1e-3 / 0.42, absmc-ext
# 6.2e-3 / 0.61, absmc-bias 2.0e-2 / 0.60); against these, the terms the laws impose reach
# 0.4-0.6 m/s^2 and 11-33 rad/s^2 in the same flights.
DYN_BOUND = {"bsc": (0.03, 2.5), "absmc": (0.02, 1.3), "absmc-ext": (0.02, 1.8),
             "absmc-bias": (0.06, 1.8)}


def _bounds6(pair):
    return (pair[0],) * 3 + (pair[1],) * 3


def test_backstepping_errors_obey_the_designed_linear_dynamics():
    """BSC, Lemma 1 on every axis: with z = e' + a0 e (the virtual error of eq. 14),
    z' = -a1 z - e, i.e. e'' + (a0 + a1) e' + (1 + a0 a1) e = 0 (eq. 16's V2' = -a0 e^2 -
    a1 z^2 follows). Attitude errors against the filter's desired angles (its derivatives by
    finite differences of the logged angles, not the law's), position errors against the
    helix, less the attitude-lag term Delta. Measured at 1 kHz: position 5.7e-3, 9.5e-3,
    7.9e-4 m/s^2; roll, pitch 0.77, 0.83 rad/s^2, yaw 2e-5; each halves at 2 kHz."""
    def residual(f):
        g = f["gains"]
        a0, a1 = _gain6(g, "a0_pos_1_s", "a0_att_1_s"), _gain6(g, "a1_pos_1_s", "a1_att_1_s")
        z = f["de"] + a0 * f["e"]
        z_dot = f["dde"] + a0 * f["de"]
        r = z_dot + a1 * z + f["e"]
        r[:3] -= f["coupling"]
        return r
    _assert_discretisation(_per_axis("bsc", residual), _bounds6(DYN_BOUND["bsc"]), "bsc")


def _surface(f):
    g = f["gains"]
    return _gain6(g, "c0_pos_1_s", "c0_att_1_s") * f["e"] + f["de"]


@pytest.mark.parametrize("name", ADAPTIVE)
def test_sliding_surface_follows_the_reaching_law(name):
    """S = c0 e + e' obeys S' = -e - c1_hat tanh(S/eps) + (rho - k) w - b_hat (eqs. 26-32 and
    section 9 substituted into the axis dynamics; k the truth's kf/m, ka/I, w = q' or q'|q'|;
    rho - k = 0 for absmc, b_hat = 0 but for absmc-bias), with c1_hat, rho, b_hat as logged.
    Measured at 1 kHz: position 2.3e-3-2.0e-2 m/s^2, roll/pitch 0.38-0.61 rad/s^2, yaw < 1e-5;
    each halves at 2 kHz."""
    def residual(f):
        g = f["gains"]
        S = _surface(f)
        eps = _gain6(g, "eps_pos_m_s", "eps_att_rad_s")
        c0 = _gain6(g, "c0_pos_1_s", "c0_att_1_s")
        s_dot = c0 * f["de"] + f["dde"]
        design = (-f["e"] - f["c1"] * np.tanh(S / eps)
                  + (f["rho"] - np.array(K_TRUE)[:, None]) * f["w"] - f["bias"])
        r = s_dot - design
        r[:3] -= f["coupling"]
        return r
    _assert_discretisation(_per_axis(name, residual), _bounds6(DYN_BOUND[name]), name)


# command-filter residual bounds [rad], 3x the measured (bsc 1.1e-6, absmc 3.3e-7, absmc-ext
# 4.2e-7, absmc-bias 9.8e-6; second order: a quarter at 2 kHz)
FILTER_BOUND = {"bsc": 3.5e-6, "absmc": 1e-6, "absmc-ext": 1.3e-6, "absmc-bias": 3e-5}


@pytest.mark.parametrize("name", ("bsc", *ADAPTIVE))
def test_desired_angles_follow_the_command_filter_driven_by_eq20(name):
    """The position layer's direction: the logged (filtered) phi_d, theta_d obey the command
    filter x'' + 2 wn x' + wn^2 (x - r) = 0 (section 5.2) over each period, with r the angles
    of eq. 20 that the test computes from its own virtual control (eq. 19 or 26-32). Residual
    as (x'' / wn^2 + 2 x' / wn + x - r) [rad], against |x - r| up to 0.12 rad in these flights.
    Its magnitude (eq. 10) is in the error-dynamics tests: Delta is taken on the direction
    only."""
    def residual(f):
        wn = f["gains"].filter_wn_rad_s
        return np.array([x2 / wn ** 2 + 2.0 * x1 / wn + xm - r for xm, x1, x2, r in f["filter"]])
    _assert_discretisation(_per_axis(name, residual), (FILTER_BOUND[name],) * 2, name, 1e-12)


# update-law residual bounds (1 kHz): position axes are exact to rounding (<= 4.5e-13); on the
# attitude axes S carries the finite-difference error of the desired rates (second order):
# c1_hat measured 9.7e-6 (absmc-ext), 4.4e-5 (absmc-bias); rho 2.1e-5, 8.9e-2 (gamma 20 and
# large q'|q'| there); b_hat only on position. Against updates of 0.4-30 per second (and 2x
# those for a flipped sign).
UPDATE_BOUND = {"absmc": {"c1": 3e-5}, "absmc-ext": {"c1": 3e-5, "rho": 6e-5},
                "absmc-bias": {"c1": 1.5e-4, "rho": 0.3, "bias": 1e-11}}


def _free_ticks(f, key):
    """Per axis, the ticks at which the law adapts freely: nothing saturated at the tick (the
    law freezes its estimates then) and the estimate's next value strictly inside its bounds
    (no projection: departure 7). The update laws hold there even when the rest of the flight
    leaves the design's premise, as a wrong sign makes it do."""
    g, nxt = f["gains"], f[f"{key}_next"]
    if key == "c1":  # c1_hat only grows by design, so only its upper bound is enforced
        inside = nxt < _gain6(g, "c1_max_pos_m_s2", "c1_max_att_rad_s2")
    elif key == "rho":
        inside = ((nxt > np.array((g.rho_min_pos_1_s,) * 3 + (g.rho_min_att_1_rad,) * 3)[:, None])
                  & (nxt < np.array((g.rho_max_pos_1_s,) * 3 + (g.rho_max_att_1_rad,) * 3)[:, None]))
    else:
        inside = np.abs(nxt) < _gain6(g, "bias_max_pos_m_s2", "bias_max_att_rad_s2")
    return inside & (f["sat"] == 0.0)


@pytest.mark.parametrize("name", ADAPTIVE)
def test_each_estimate_moves_as_its_adaptation_law_says(name):
    """The logged estimates' forward differences against the laws, with S and the regressors
    computed here: dc1_hat/dt = r |S| (eq. 27), drho/dt = -gamma S w (eqs. 33, 38; w = q' on
    position, q'|q'| on attitude), db_hat/dt = +gamma_b S (section 9), at every tick where the
    law adapts freely (in these flights: all of them). The sign is the design: a flipped one
    makes the residual twice the update itself."""
    def residual(f, key):
        g, S, dt = f["gains"], _surface(f), f["dt"]
        rate = (f[f"{key}_next"] - f[key]) / dt
        if key == "c1":
            return rate - _gain6(g, "r_pos_1_s2", "r_att_1_s2") * np.abs(S)
        if key == "rho":
            return rate + _gain6(g, "gamma_pos_1_m2", "gamma_att_s2_rad4") * S * f["w"]
        return rate - _gain6(g, "gamma_b_pos_1_s2", "gamma_b_att_1_s2") * S
    wrong = []  # every estimate is checked before failing: the message names each wrong one
    for key, bound in UPDATE_BOUND[name].items():
        worst = []
        for hz in RATES_HZ:
            f = flight(name, hz)
            free = _free_ticks(f, key)
            assert (free.sum(axis=1) >= 100).all(), f"{name} {key}: hardly ever adapting freely"
            worst.append(np.max(np.where(free, np.abs(residual(f, key)), 0.0), axis=1))
        for axis, (r1, r2) in enumerate(zip(*worst)):
            # position: rounding only; attitude: second order in dt
            if r1 > bound or r2 > SHRINK * r1 + 1e-11:
                wrong.append(f"{key} axis {axis}: residual {r1:.3g} (bound {bound:.3g}), "
                             f"{r2:.3g} at 2 kHz")
    assert not wrong, f"{name}: " + "; ".join(wrong)
    f = flight(name, RATES_HZ[0])
    _ideal(f)  # (and so every tick was checked)
    for key in UPDATE_BOUND[name]:  # every estimate did move: the check is not vacuous
        assert np.max(np.abs(f[f"{key}_next"] - f[key])[:3]) > 1e-5, key


# V' residual bounds (1 kHz), position / attitude, 3x the measured worst axis: absmc 1.6e-3 /
# 0.33, absmc-ext 1.6e-3 / 0.33, absmc-bias 7.5e-3 / 1.35 (each halves at 2 kHz)
LYAP_BOUND = {"absmc": (5e-3, 1.0), "absmc-ext": (5e-3, 1.0), "absmc-bias": (0.025, 4.0)}


def _lyapunov(f):
    """Per axis (V' by forward difference, the design's V', the terms the proof bounds)."""
    g, S, e = f["gains"], _surface(f), f["e"]
    c0 = _gain6(g, "c0_pos_1_s", "c0_att_1_s")
    eps = _gain6(g, "eps_pos_m_s", "eps_att_rad_s")
    r = _gain6(g, "r_pos_1_s2", "r_att_1_s2")
    k = np.array(K_TRUE)[:, None]
    # c1* = 0: the ideal model has no disturbance, so D = 0 bounds it (Assumption 1)
    V = 0.5 * e ** 2 + 0.5 * S ** 2 + f["c1"] ** 2 / (2.0 * r)
    if f["name"] != "absmc":
        gam = _gain6(g, "gamma_pos_1_m2", "gamma_att_s2_rad4")
        V = V + np.where(gam > 0, (f["rho"] - k) ** 2 / (2.0 * np.where(gam > 0, gam, 1.0)), 0.0)
    if f["name"] == "absmc-bias":  # the truth's bias is zero
        gb = _gain6(g, "gamma_b_pos_1_s2", "gamma_b_att_1_s2")
        V = V + np.where(gb > 0, f["bias"] ** 2 / (2.0 * np.where(gb > 0, gb, 1.0)), 0.0)
    v_dot = (V[:, 1:] - V[:, :-1]) / f["dt"]
    bounded = f["c1"] * (np.abs(S) - S * np.tanh(S / eps))  # tanh's boundary layer, >= 0
    bounded[:3] += S[:3] * f["coupling"]  # the cascade: the attitude lags eq. 20's angles
    return v_dot, (-c0 * e ** 2 + bounded)[:, :-1], bounded[:, :-1]


@pytest.mark.parametrize("name", ADAPTIVE)
def test_lyapunov_derivative_is_the_designed_one_and_non_positive_up_to_the_bounded_terms(name):
    """V = e^2/2 + S^2/2 + c1_hat^2/(2r) + (rho - k)^2/(2 gamma) + b_hat^2/(2 gamma_b) per axis
    (eqs. 34-37 with c1* = 0, and section 9's V5): along the flight V' (forward difference)
    equals -c0 e^2 + c1_hat (|S| - S tanh(S/eps)) [+ S Delta on position], the cross terms
    S (rho - k) w and S b_hat having cancelled against the adaptation laws; so V' minus the
    boundary-layer and cascade terms is at most -c0 e^2 <= 0 (up to the same residual).
    Measured residual at 1 kHz: see LYAP_BOUND; halves at 2 kHz."""
    def residual(f):
        v_dot, design, _ = _lyapunov(f)
        return v_dot - design
    bounds = _bounds6(LYAP_BOUND[name])
    _assert_discretisation(_per_axis(name, residual), bounds, name)
    v_dot, _, bounded = _lyapunov(flight(name, RATES_HZ[0]))
    worst = np.max(v_dot - bounded, axis=1)
    assert (worst <= np.array(bounds)).all(), worst


def test_pid_integrators_settle_where_they_cancel_a_constant_disturbance():
    """PID on the ideal model at hover with a constant disturbance d (0.4, -0.3, 0.5 m/s^2;
    0.6, -0.4, 0.2 rad/s^2): at equilibrium the velocity loop's integrator must hold -d on
    position (a_sp = a_d + K (v_sp - v) + i, and the vehicle's acceleration a_sp + d is zero)
    and the rate loop's -d on attitude; the position error then decays to zero. The
    integrators are also summed here from the logged states (the velocity setpoint
    v_d + Kp (p_d - p), i += Ki (v_sp - v) dt) and must equal the law's. Measured after 20 s:
    |i + d| <= 2.7e-5, error 7.6e-6 m, shrinking 10.7x from 15 s to 20 s (convergence, not an
    offset); the summed integrator equals the law's to 1e-15."""
    d = (0.4, -0.3, 0.5, 0.6, -0.4, 0.2)
    scn = dataclasses.replace(NOMINAL, trajectory=Hover((0.0, 0.0, 1.0)),
                              disturbance_table={"kind": "constant", "value": list(d)},
                              timing=dataclasses.replace(NOMINAL.timing, duration_s=20.0))
    ctrl = make_controller("pid", MODEL)
    res = fly("pid", scn, controller=ctrl, x0=(0.0, 0.0, 1.0) + (0.0,) * 9)
    L = res.log
    assert not L["saturated"].any()
    integ = np.array(ctrl.status.integrators)
    assert np.max(np.abs(integ + np.array(d))) <= 1e-4, integ
    g, dt = ctrl.gains, 1.0 / scn.timing.control_rate_hz
    pos = np.array([L["x"], L["y"], L["z"]])
    vel = np.array([L["vx"], L["vy"], L["vz"]])
    ref = np.array([0.0, 0.0, 1.0])[:, None]
    v_sp = np.array(g.pos_p_1_s)[:, None] * (ref - pos)  # no limit acts at these errors
    summed = np.sum(np.array(g.vel_i_1_s2)[:, None] * (v_sp - vel) * dt, axis=1)
    assert np.allclose(summed, integ[:3], rtol=1e-9, atol=1e-12), (summed, integ[:3])
    t, err = L["t"], L["err_m"]
    late = err[t >= 19.99].max()
    assert late <= 3e-5, late
    assert late <= 0.2 * err[(t >= 14.99) & (t < 15.0)].max()
