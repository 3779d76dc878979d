"""The per-equation checks of tests/test_controllers.py (test_bsc_implements_eq19_and_eq23,
test_absmc_implements_eqs_26_to_31), mid-flight: after 200 ticks of a closed-loop flight from
a start off the helix, where the command filter's desired angles move (non-zero first and
second derivatives, asserted) and the estimates and integrators have left their initial values.
At the first update the filter sits on its input with zero derivatives, so there a law that
dropped a desired rate or acceleration looked right.

Everything the law computes is recomputed here from the paper's definitions, written out in
this file: the virtual controls (eqs. 19, 26, 28, 32; docs/paper.md section 9 for the bias
law), thrust and angles (eqs. 10, 20), one step of the critically damped command filter
(section 5.2: the solution of x'' = wn^2 (r - x) - 2 wn x' for an input held over the step)
from the filter state the controller reports before the update, the attitude laws (eqs. 23,
31, 38) with the drift of eq. 8 (omega_r from the vehicle's own mixer on the previous command),
the estimates' Euler step and the adaptive laws (eqs. 27, 33, 38), and PID's cascade. No helper
of controllers/ is called.
"""
from __future__ import annotations

import math

import pytest

from controllers import make_controller
from controllers.params import ModelParams
from controllers.types import State
from quadlink.base.trajectories import Helix
from sim_bridge.mixer import mix
from sim_bridge.params import VehicleParams
from sim_bridge.physics import Physics

MODEL = ModelParams()
VEHICLE = VehicleParams()
DT = 1e-3
X0 = (0.8, 0.15, 0.85, 0.0, 0.0, 0.0, 0.05, -0.04, 0.1, 0.0, 0.0, 0.0)
K_CHECK = 200
TOL = dict(rel=1e-9, abs=1e-12)


def _midflight(name: str):
    """Fly `name` K_CHECK ticks (physics and control at 1 kHz, the ideal model, from X0 under
    the helix), then one more update. Returns (state, reference, previous command, status
    before, command, status after)."""
    ctrl = make_controller(name, MODEL)
    phys = Physics(VEHICLE, None, dt_s=DT, x0=X0)
    traj = Helix()
    prev = None
    for k in range(K_CHECK + 1):
        x = phys.x
        s = State(x[0:3], x[3:6], x[6:9], x[9:12])
        r = traj.sample(k * DT)
        before = ctrl.status
        cmd = ctrl.update(s, r, DT)
        if k == K_CHECK:
            return s, r, prev, before, cmd, ctrl.status
        phys.set_command(cmd.thrust_n, *cmd.moment_b_nm)
        phys.step()
        prev = cmd


def _filter_step(x0, v0, r, h, wn):
    """x, x', x'' after h [s] of x'' = wn^2 (r - x) - 2 wn x' from (x0, v0), r held."""
    e0 = x0 - r
    b = v0 + wn * e0
    decay = math.exp(-wn * h)
    e = (e0 + b * h) * decay
    v = (v0 - wn * b * h) * decay
    return r + e, v, -wn * wn * e - 2.0 * wn * v


def _eq10_20(v, psi_d):
    """Thrust (eq. 10) and desired (phi, theta) (eq. 20) for the virtual control v."""
    w = v[2] + MODEL.g_m_s2
    theta = math.atan((v[0] * math.cos(psi_d) + v[1] * math.sin(psi_d)) / w)
    phi = math.atan(math.cos(theta) * (v[0] * math.sin(psi_d) - v[1] * math.cos(psi_d)) / w)
    return MODEL.mass_kg * math.sqrt(v[0] ** 2 + v[1] ** 2 + w ** 2), phi, theta


def _desired_angles(before, raw, wn, read_at=1.0):
    """The filter advanced from the reported state by read_at * DT (what the attitude layer
    reads) and by DT (what the controller reports and keeps): per angle (x, x', x'')."""
    xs, vs = before.filter_euler_rad, before.filter_rate_rad_s
    read = [_filter_step(xs[j], vs[j], raw[j], read_at * DT, wn) for j in range(2)]
    end = [_filter_step(xs[j], vs[j], raw[j], DT, wn) for j in range(2)]
    return read, end


def _drift(s: State, wr: float, drag: bool = True):
    """f_j of eq. 8 (everything on the axis but u and d), with the model's numbers; without
    the angular drag when the law estimates it."""
    m = MODEL
    dphi, dth, dpsi = s.euler_rate_rad_s
    k = 1.0 if drag else 0.0
    return ((((m.iyy_kg_m2 - m.izz_kg_m2) * dth * dpsi - m.jr_kg_m2 * dth * wr
              - k * m.kax_nm_s2 * dphi * abs(dphi)) / m.ixx_kg_m2),
            (((m.izz_kg_m2 - m.ixx_kg_m2) * dphi * dpsi + m.jr_kg_m2 * dphi * wr
              - k * m.kay_nm_s2 * dth * abs(dth)) / m.iyy_kg_m2),
            (((m.ixx_kg_m2 - m.iyy_kg_m2) * dphi * dth
              - k * m.kaz_nm_s2 * dpsi * abs(dpsi)) / m.izz_kg_m2))


def _omega_r(cmd) -> float:
    """The rotor-speed sum of the previous command, by the vehicle's mixer."""
    (_, _, _, _, wr), _ = mix(cmd.thrust_n, *cmd.moment_b_nm, VEHICLE)
    return wr


def _attitude_errors(s, r, read):
    """Per axis (e, e', q_dd_d) against the filter's reading (roll, pitch) and the reference
    (yaw, wrapped)."""
    out = []
    for j in range(2):
        x, v, a = read[j]
        out.append((s.euler_rad[j] - x, s.euler_rate_rad_s[j] - v, a))
    e = (s.euler_rad[2] - r.yaw_rad + math.pi) % (2.0 * math.pi) - math.pi
    out.append((e, s.euler_rate_rad_s[2] - r.yaw_rate_rad_s, r.yaw_acc_rad_s2))
    return out


def _filter_moved(read):
    for x, v, a in read:
        assert abs(v) > 1e-3 and abs(a) > 1e-2, "the filter is not moving: not a mid-flight check"


def test_bsc_implements_eq19_and_eq23_mid_flight():
    s, r, prev, before, cmd, _ = _midflight("bsc")
    g = make_controller("bsc", MODEL).gains
    kf = (MODEL.kfx_n_s_m / MODEL.mass_kg, MODEL.kfy_n_s_m / MODEL.mass_kg,
          MODEL.kfz_n_s_m / MODEL.mass_kg)
    v = []
    for i in range(3):
        e, de = s.pos_w_m[i] - r.pos_w_m[i], s.vel_w_m_s[i] - r.vel_w_m_s[i]
        a0, a1 = g.a0_pos_1_s[i], g.a1_pos_1_s[i]
        v.append(-e - a0 * de + r.acc_w_m_s2[i] - a1 * (de + a0 * e) + kf[i] * s.vel_w_m_s[i])  # eq. 19
    u1, phi_r, th_r = _eq10_20(v, r.yaw_rad)
    assert cmd.thrust_n == pytest.approx(u1, **TOL)
    read, end = _desired_angles(before, (phi_r, th_r), g.filter_wn_rad_s)
    _filter_moved(read)
    assert cmd.att_d_euler_rad[:2] == pytest.approx((end[0][0], end[1][0]), **TOL)
    f = _drift(s, _omega_r(prev))
    for j, ((e, de, dd), inertia, u) in enumerate(zip(_attitude_errors(s, r, read), MODEL.inertia,
                                                       cmd.moment_b_nm)):
        a0, a1 = g.a0_att_1_s[j], g.a1_att_1_s[j]
        nu = -e - a0 * de + dd - a1 * (de + a0 * e)  # eq. 23
        assert u == pytest.approx(inertia * (nu - f[j]), **TOL), j


@pytest.mark.parametrize("name", ["absmc", "absmc-ext", "absmc-bias"])
def test_absmc_family_implements_its_equations_mid_flight(name):
    """Eqs. 26-31 (absmc), 32-38 (absmc-ext), section 9 (absmc-bias: b_hat subtracted, the
    filter read at filter_read_at of the period), and each estimate's Euler step and law."""
    s, r, prev, before, cmd, after = _midflight(name)
    g = make_controller(name, MODEL).gains
    ext = name != "absmc"
    dt = DT
    # the estimates in use: last update's values advanced by dt times their derivatives, then
    # projected onto their bounds (departure 7)
    def step(vals, dots, lo, hi):
        return tuple(min(max(v + dt * d, a), b) for v, d, a, b in zip(vals, dots, lo, hi))
    c1 = step(before.c1_hat, before.c1_hat_dot, (0.0,) * 6, g.c1_max_pos_m_s2 + g.c1_max_att_rad_s2)
    assert cmd.diag.c1_hat == pytest.approx(c1, **TOL)
    if ext:
        rho = step(before.rho, before.rho_dot,
                   (g.rho_min_pos_1_s,) * 3 + (g.rho_min_att_1_rad,) * 3,
                   (g.rho_max_pos_1_s,) * 3 + (g.rho_max_att_1_rad,) * 3)
        assert cmd.diag.rho == pytest.approx(rho, **TOL)
    else:
        rho = MODEL.drag_over_mass() + MODEL.drag_over_inertia()
    bias = (0.0,) * 6
    if name == "absmc-bias":
        bmax = g.bias_max_pos_m_s2 + g.bias_max_att_rad_s2
        bias = step(before.bias, before.bias_dot, tuple(-b for b in bmax), bmax)
        assert cmd.diag.bias == pytest.approx(bias, **TOL)
        assert max(abs(b) for b in bias[:3]) > 1e-3  # it has learnt something
    assert max(abs(a - b) for a, b in zip(c1, g.c1_init_pos_m_s2 + g.c1_init_att_rad_s2)) > 1e-3
    eps = g.eps_pos_m_s + g.eps_att_rad_s
    c0 = g.c0_pos_1_s + g.c0_att_1_s
    S, v = [], []
    for i in range(3):
        e, de = s.pos_w_m[i] - r.pos_w_m[i], s.vel_w_m_s[i] - r.vel_w_m_s[i]
        S.append(c0[i] * e + de)
        v.append(-e - c0[i] * de + r.acc_w_m_s2[i] - c1[i] * math.tanh(S[i] / eps[i])
                 + rho[i] * s.vel_w_m_s[i] - bias[i])  # eqs. 26, 28, 32; section 9
    u1, phi_r, th_r = _eq10_20(v, r.yaw_rad)
    assert cmd.thrust_n == pytest.approx(u1, **TOL)
    read, end = _desired_angles(before, (phi_r, th_r), g.filter_wn_rad_s,
                                getattr(g, "filter_read_at", 1.0))
    _filter_moved(read)
    assert cmd.att_d_euler_rad[:2] == pytest.approx((end[0][0], end[1][0]), **TOL)
    f = _drift(s, _omega_r(prev), drag=not ext)
    reg = [q * abs(q) for q in s.euler_rate_rad_s]
    for j, ((e, de, dd), inertia, u) in enumerate(zip(_attitude_errors(s, r, read), MODEL.inertia,
                                                       cmd.moment_b_nm)):
        S.append(c0[3 + j] * e + de)
        nu = -e - c0[3 + j] * de + dd - c1[3 + j] * math.tanh(S[-1] / eps[3 + j])  # eq. 31
        extra = rho[3 + j] * reg[j] if ext else 0.0  # eq. 38: the drag from the estimate
        assert u == pytest.approx(inertia * (nu - f[j] + extra - bias[3 + j]), **TOL), j
    assert cmd.diag.sliding == pytest.approx(tuple(S), **TOL)
    # the laws' derivatives for the next update
    assert after.c1_hat_dot == pytest.approx(
        tuple(k * abs(x) for k, x in zip(g.r_pos_1_s2 + g.r_att_1_s2, S)), **TOL)  # eq. 27
    if ext:
        w = s.vel_w_m_s + tuple(reg)
        assert after.rho_dot == pytest.approx(tuple(  # eqs. 33, 38
            -k * x * ww for k, x, ww in zip(g.gamma_pos_1_m2 + g.gamma_att_s2_rad4, S, w)), **TOL)
    if name == "absmc-bias":
        assert after.bias_dot == pytest.approx(tuple(
            k * x for k, x in zip(g.gamma_b_pos_1_s2 + g.gamma_b_att_1_s2, S)), **TOL)


def _body(phi, th, a, b, c):
    """W(eta) (a, b, c): Euler-angle rates to FLU body rates (docs/paper.md section 1)."""
    return (a - math.sin(th) * c, math.cos(phi) * b + math.sin(phi) * math.cos(th) * c,
            -math.sin(phi) * b + math.cos(phi) * math.cos(th) * c)


def test_pid_implements_its_cascade_mid_flight():
    """Position P, velocity PI with feed-forward, eqs. 10 and 20, the command filter, attitude
    P, rate PI with the filter's acceleration fed forward (controllers/pid.py's docstring;
    the D gains are zero by default), and both integrators' steps."""
    s, r, prev, before, cmd, after = _midflight("pid")
    g = make_controller("pid", MODEL).gains
    vi, ri = before.integrators[:3], before.integrators[3:]
    assert max(abs(x) for x in vi + ri) > 1e-4  # they have integrated something
    assert g.vel_d == (0.0,) * 3 and g.rate_d == (0.0,) * 3
    v_sp = [r.vel_w_m_s[i] + g.pos_p_1_s[i] * (r.pos_w_m[i] - s.pos_w_m[i]) for i in range(3)]
    assert math.hypot(v_sp[0], v_sp[1]) < g.vel_max_xy_m_s and abs(v_sp[2]) < g.vel_max_z_m_s
    ev = [v_sp[i] - s.vel_w_m_s[i] for i in range(3)]
    a_sp = [r.acc_w_m_s2[i] + g.vel_p_1_s[i] * ev[i] + vi[i] for i in range(3)]
    u1, phi_r, th_r = _eq10_20(a_sp, r.yaw_rad)
    assert cmd.thrust_n == pytest.approx(u1, **TOL)
    read, end = _desired_angles(before, (phi_r, th_r), g.filter_wn_rad_s)
    _filter_moved(read)
    assert cmd.att_d_euler_rad[:2] == pytest.approx((end[0][0], end[1][0]), **TOL)
    phi, th, _ = s.euler_rad
    ea = [read[0][0] - phi, read[1][0] - th,
          (r.yaw_rad - s.euler_rad[2] + math.pi) % (2.0 * math.pi) - math.pi]
    rate_ff = (read[0][1], read[1][1], r.yaw_rate_rad_s)
    eta_sp = [rate_ff[j] + g.att_p_1_s[j] * ea[j] for j in range(3)]
    w_sp = _body(phi, th, *eta_sp)
    assert all(abs(w) < lim for w, lim in zip(w_sp, g.rate_max_rad_s))
    assert cmd.rate_d_b_rad_s == pytest.approx(w_sp, **TOL)
    omega = _body(phi, th, *s.euler_rate_rad_s)
    ff = _body(phi, th, read[0][2], read[1][2], r.yaw_acc_rad_s2)
    er = [w_sp[j] - omega[j] for j in range(3)]
    for j, (inertia, u) in enumerate(zip(MODEL.inertia, cmd.moment_b_nm)):
        want = inertia * (g.rate_p_1_s[j] * er[j] + ri[j] + g.rate_ff[j] * ff[j])
        assert u == pytest.approx(want, **TOL), j
    assert after.integrators == pytest.approx(
        tuple(vi[i] + g.vel_i_1_s2[i] * ev[i] * DT for i in range(3))
        + tuple(ri[j] + g.rate_i_1_s2[j] * er[j] * DT for j in range(3)), **TOL)
