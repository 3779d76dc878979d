"""The controllers' update methods are written for speed: the command filter, the rotor model's
yaw priority and the common case of eqs. 10/20 are written out inside them, and the records are
built without their __init__ (docs/performance.md). This file keeps a plain version of each
law, built from the shared building blocks (`thrust_and_angles`, `CommandFilter`,
`RotorModel.shape`, `body_rates`, `clamp_dt`, `wrap_pi`, `project`, the dataclass
constructors), and checks that both give the same floats, bit for bit (repr, so signed zeros
count), over a 3000-step random sequence that goes through every branch: limits, rotor
saturation, yaw cut, non-finite and absurd input, clamped dt, resets and a gain swap.

The plain versions keep the fast code's order of operations where it fixes the last bit
(e.g. tanh(S * (1 / eps)), and a chain of + for the finiteness check)."""
from __future__ import annotations

import dataclasses
import functools
import math
import operator
import random
from math import isfinite, tanh

import pytest

import controllers
from controllers import make_controller
from law_oracles import (CommandFilter, RotorModel, body_rates, clamp_dt, project,
                         switch, thrust_and_angles, wrap_pi)
from controllers.params import ModelParams
from controllers.types import Command, Diagnostics, NonFiniteInput, Reference, State

MODEL = ModelParams()


class _Plain:
    """What every plain law shares: the filter, the rotor model, hold/raise on non-finite."""

    def __init__(self, model: ModelParams, gains):
        self.model = model
        self.filter = CommandFilter(gains.filter_wn_rad_s)
        self.rotors = RotorModel(model)
        self.n_limit = self.n_rotor = 0
        self.set_gains(gains)
        self.reset()

    def reset(self):
        self.filter.reset()
        self.last = None
        self.wr = 0.0
        self.reset_law()

    def hold(self):
        if self.last is None:
            raise NonFiniteInput("no earlier command")
        if not self.last.diag.held:
            self.last = dataclasses.replace(self.last, diag=dataclasses.replace(self.last.diag, held=True))
        return self.last

    def common(self, s: State, r: Reference, dt: float):
        """Finiteness of the inputs, clamped dt, and the errors' ingredients."""
        values = (*s.pos_w_m, *s.vel_w_m_s, *s.euler_rad, *s.euler_rate_rad_s, *r.pos_w_m,
                  *r.vel_w_m_s, *r.acc_w_m_s2, r.yaw_rad, r.yaw_rate_rad_s, r.yaw_acc_rad_s2)
        return isfinite(functools.reduce(operator.add, values)), clamp_dt(dt)

    def thrust(self, v, psid):
        m = self.model
        return thrust_and_angles(*v, psid, m.mass_kg, m.g_m_s2, m.thrust_max_n, math.tan(m.tilt_max_rad))

    def drift(self):
        m = self.model
        ix, iy, iz, jr = m.ixx_kg_m2, m.iyy_kg_m2, m.izz_kg_m2, m.jr_kg_m2
        return ((iy - iz) / ix, (iz - ix) / iy, (ix - iy) / iz, jr / ix, jr / iy)

    def finish(self, u1, u2, u3, u4, rates, phid, thd, psid, sat):
        """Output check, yaw priority; returns (u4, sat) or None (non-finite: filter undone)."""
        p, q, r = rates
        if not isfinite(u1 + u2 + u3 + u4 + p + q + r + phid + thd):
            self.filter.undo()
            return None
        u4, wr, rotor_sat = self.rotors.shape(u1, u2, u3, u4)
        if not isfinite(u4 + wr):  # absurd moments overflowed in the rotor model
            self.filter.undo()
            return None
        self.wr = wr
        self.n_limit += sat  # eqs. 10/20 limited thrust or tilt
        self.n_rotor += rotor_sat  # yaw cut, or a rotor out of range
        return u4, sat or rotor_sat

    def record(self, u1, u2, u3, u4, rates, phid, thd, psid, diag):
        self.last = Command(u1, (u2, u3, u4), (phid, thd, psid), rates, diag)
        return self.last


class PlainBSC(_Plain):
    def set_gains(self, g):
        self.g = g

    def reset_law(self):
        pass

    def update(self, s, r, dt):
        ok, dt = self.common(s, r, dt)
        if not ok:
            return self.hold()
        g, m = self.g, self.model
        kf = m.drag_over_mass()
        v = [-e - a0 * de + acc - a1 * (de + a0 * e) + k * q_dot
             for e, de, acc, a0, a1, k, q_dot in zip(
                 map(operator.sub, s.pos_w_m, r.pos_w_m), map(operator.sub, s.vel_w_m_s, r.vel_w_m_s),
                 r.acc_w_m_s2, g.a0_pos_1_s, g.a1_pos_1_s, kf, s.vel_w_m_s)]
        u1, phi_r, th_r, sat = self.thrust(v, r.yaw_rad)
        phid, dphid, ddphid, thd, dthd, ddthd = self.filter.update(phi_r, th_r, dt)
        phi, th, psi = s.euler_rad
        dphi, dth, dpsi = s.euler_rate_rad_s
        e = (phi - phid, th - thd, wrap_pi(psi - r.yaw_rad))
        de = (dphi - dphid, dth - dthd, dpsi - r.yaw_rate_rad_s)
        dd = (ddphid, ddthd, r.yaw_acc_rad_s2)
        nu = [-e[j] - a0 * de[j] + dd[j] - a1 * (de[j] + a0 * e[j])
              for j, a0, a1 in zip(range(3), g.a0_att_1_s, g.a1_att_1_s)]
        cg1, cg2, cg3, jr1, jr2 = self.drift()
        kax, kay, kaz = m.drag_over_inertia()
        wr = self.wr
        u2 = m.ixx_kg_m2 * (nu[0] - cg1 * dth * dpsi + jr1 * dth * wr + kax * dphi * abs(dphi))
        u3 = m.iyy_kg_m2 * (nu[1] - cg2 * dphi * dpsi - jr2 * dphi * wr + kay * dth * abs(dth))
        u4 = m.izz_kg_m2 * (nu[2] - cg3 * dphi * dth + kaz * dpsi * abs(dpsi))
        virt = (dphid - g.a0_att_1_s[0] * e[0], dthd - g.a0_att_1_s[1] * e[1],
                r.yaw_rate_rad_s - g.a0_att_1_s[2] * e[2])
        rates = body_rates(phi, th, *virt)
        done = self.finish(u1, u2, u3, u4, rates, phid, thd, r.yaw_rad, sat)
        if done is None:
            return self.hold()
        u4, sat = done
        return self.record(u1, u2, u3, u4, rates, phid, thd, r.yaw_rad, Diagnostics(saturated=sat))


class PlainABSMC(_Plain):
    extended = False

    def set_gains(self, g):
        self.g = g
        self.cmax = g.c1_max_pos_m_s2 + g.c1_max_att_rad_s2
        if self.extended:
            self.rlo = (g.rho_min_pos_1_s,) * 3 + (g.rho_min_att_1_rad,) * 3
            self.rhi = (g.rho_max_pos_1_s,) * 3 + (g.rho_max_att_1_rad,) * 3
        if hasattr(self, "c1"):
            self.c1 = tuple(min(c, hi) for c, hi in zip(self.c1, self.cmax))
            if self.extended:
                self.rho = tuple(max(lo, min(v, hi)) for v, lo, hi in zip(self.rho, self.rlo, self.rhi))

    def reset_law(self):
        g, m = self.g, self.model
        self.c1 = g.c1_init_pos_m_s2 + g.c1_init_att_rad_s2
        self.rho = m.drag_over_mass() + m.drag_over_inertia()
        if self.extended:
            self.rho = tuple(project(v, lo, hi) for v, lo, hi in zip(self.rho, self.rlo, self.rhi))
        self.c1dot = self.rhodot = (0.0,) * 6
        self.adapting = False

    def sw(self, s, eps, sign):
        return switch(s, eps, "sign") if sign else tanh(s * (1.0 / eps))

    def update(self, s, r, dt):
        ok, dt = self.common(s, r, dt)
        if not ok:
            return self.hold()
        g, m = self.g, self.model
        c1, rho = self.c1, self.rho
        if self.adapting:  # forward Euler over the last interval, then projection (eq. 27, 33, 38)
            c1 = tuple(project(c + dt * d, 0.0, hi) for c, d, hi in zip(c1, self.c1dot, self.cmax))
            if self.extended:
                rho = tuple(project(v + dt * d, lo, hi)
                            for v, d, lo, hi in zip(rho, self.rhodot, self.rlo, self.rhi))
        sign_att = g.switch == "sign"
        sign_pos = sign_att and g.sign_in_position
        c0 = g.c0_pos_1_s + g.c0_att_1_s
        eps = g.eps_pos_m_s + g.eps_att_rad_s
        e = list(map(operator.sub, s.pos_w_m, r.pos_w_m))
        de = list(map(operator.sub, s.vel_w_m_s, r.vel_w_m_s))
        S = [c0[i] * e[i] + de[i] for i in range(3)]
        v = [-e[i] - c0[i] * de[i] + r.acc_w_m_s2[i] - c1[i] * self.sw(S[i], eps[i], sign_pos)
             + rho[i] * s.vel_w_m_s[i] for i in range(3)]
        u1, phi_r, th_r, sat = self.thrust(v, r.yaw_rad)
        phid, dphid, ddphid, thd, dthd, ddthd = self.filter.update(phi_r, th_r, dt)
        phi, th, psi = s.euler_rad
        dphi, dth, dpsi = s.euler_rate_rad_s
        e += [phi - phid, th - thd, wrap_pi(psi - r.yaw_rad)]
        de += [dphi - dphid, dth - dthd, dpsi - r.yaw_rate_rad_s]
        dd = (ddphid, ddthd, r.yaw_acc_rad_s2)
        S += [c0[j] * e[j] + de[j] for j in range(3, 6)]
        w = [q * abs(q) for q in s.euler_rate_rad_s]  # the attitude regressor q_dot |q_dot|
        nu = [-e[j] - c0[j] * de[j] + dd[j - 3] - c1[j] * self.sw(S[j], eps[j], sign_att)
              for j in range(3, 6)]
        cg1, cg2, cg3, jr1, jr2 = self.drift()
        wr = self.wr
        u2 = m.ixx_kg_m2 * (nu[0] - cg1 * dth * dpsi + jr1 * dth * wr + rho[3] * w[0])
        u3 = m.iyy_kg_m2 * (nu[1] - cg2 * dphi * dpsi - jr2 * dphi * wr + rho[4] * w[1])
        u4 = m.izz_kg_m2 * (nu[2] - cg3 * dphi * dth + rho[5] * w[2])
        virt = (dphid - c0[3] * e[3], dthd - c0[4] * e[4], r.yaw_rate_rad_s - c0[5] * e[5])
        rates = body_rates(phi, th, *virt)
        done = self.finish(u1, u2, u3, u4, rates, phid, thd, r.yaw_rad, sat)
        if done is None:
            return self.hold()
        u4, sat = done
        self.adapting = not sat
        if not sat:
            rr = g.r_pos_1_s2 + g.r_att_1_s2
            self.c1dot = tuple(k * abs(x) for k, x in zip(rr, S))
            if self.extended:
                gam = g.gamma_pos_1_m2 + g.gamma_att_s2_rad4
                self.rhodot = tuple(-k * x * reg for k, x, reg in zip(gam, S, (*s.vel_w_m_s, *w)))
        self.c1, self.rho = c1, rho
        return self.record(u1, u2, u3, u4, rates, phid, thd, r.yaw_rad,
                           Diagnostics(tuple(S), c1, rho if self.extended else None, sat, False))


class PlainABSMCExt(PlainABSMC):
    extended = True


class PlainABSMCBias(PlainABSMCExt):
    """absmc-bias: the extended law with b_hat subtracted in both layers, db_hat/dt = gamma_b S,
    projected onto [-b_max, b_max] and frozen with the other estimates."""

    def set_gains(self, g):
        PlainABSMCExt.set_gains(self, g)
        self.bmax = g.bias_max_pos_m_s2 + g.bias_max_att_rad_s2
        if hasattr(self, "b"):
            self.b = tuple(project(v, -hi, hi) for v, hi in zip(self.b, self.bmax))

    def reset_law(self):
        PlainABSMCExt.reset_law(self)
        self.b = self.bdot = (0.0,) * 6

    def update(self, s, r, dt):
        ok, dt = self.common(s, r, dt)
        if not ok:
            return self.hold()
        g, m = self.g, self.model
        c1, rho, b = self.c1, self.rho, self.b
        if self.adapting:
            c1 = tuple(project(c + dt * d, 0.0, hi) for c, d, hi in zip(c1, self.c1dot, self.cmax))
            rho = tuple(project(v + dt * d, lo, hi)
                        for v, d, lo, hi in zip(rho, self.rhodot, self.rlo, self.rhi))
            b = tuple(project(v + dt * d, -hi, hi) for v, d, hi in zip(b, self.bdot, self.bmax))
        sign_att = g.switch == "sign"
        sign_pos = sign_att and g.sign_in_position
        c0 = g.c0_pos_1_s + g.c0_att_1_s
        eps = g.eps_pos_m_s + g.eps_att_rad_s
        e = list(map(operator.sub, s.pos_w_m, r.pos_w_m))
        de = list(map(operator.sub, s.vel_w_m_s, r.vel_w_m_s))
        S = [c0[i] * e[i] + de[i] for i in range(3)]
        v = [-e[i] - c0[i] * de[i] + r.acc_w_m_s2[i] - c1[i] * self.sw(S[i], eps[i], sign_pos)
             + rho[i] * s.vel_w_m_s[i] - b[i] for i in range(3)]
        u1, phi_r, th_r, sat = self.thrust(v, r.yaw_rad)
        end = self.filter.update(phi_r, th_r, dt)
        phid, dphid, ddphid, thd, dthd, ddthd = end
        if g.filter_read_at != 1.0:  # read the filter part-way, keep its end-of-period state
            stored = self.filter.state
            self.filter.undo()
            phid, dphid, ddphid, thd, dthd, ddthd = self.filter.update(phi_r, th_r,
                                                                        g.filter_read_at * dt)
            self.filter.undo()
            self.filter.update(phi_r, th_r, dt)
            assert self.filter.state == stored
        phi, th, psi = s.euler_rad
        dphi, dth, dpsi = s.euler_rate_rad_s
        e += [phi - phid, th - thd, wrap_pi(psi - r.yaw_rad)]
        de += [dphi - dphid, dth - dthd, dpsi - r.yaw_rate_rad_s]
        dd = (ddphid, ddthd, r.yaw_acc_rad_s2)
        S += [c0[j] * e[j] + de[j] for j in range(3, 6)]
        w = [q * abs(q) for q in s.euler_rate_rad_s]
        nu = [-e[j] - c0[j] * de[j] + dd[j - 3] - c1[j] * self.sw(S[j], eps[j], sign_att)
              for j in range(3, 6)]
        cg1, cg2, cg3, jr1, jr2 = self.drift()
        wr = self.wr
        u2 = m.ixx_kg_m2 * (nu[0] - cg1 * dth * dpsi + jr1 * dth * wr + rho[3] * w[0] - b[3])
        u3 = m.iyy_kg_m2 * (nu[1] - cg2 * dphi * dpsi - jr2 * dphi * wr + rho[4] * w[1] - b[4])
        u4 = m.izz_kg_m2 * (nu[2] - cg3 * dphi * dth + rho[5] * w[2] - b[5])
        virt = (dphid - c0[3] * e[3], dthd - c0[4] * e[4], r.yaw_rate_rad_s - c0[5] * e[5])
        rates = body_rates(phi, th, *virt)
        done = self.finish(u1, u2, u3, u4, rates, phid, thd, r.yaw_rad, sat)
        if done is None:
            return self.hold()
        u4, sat = done
        self.adapting = not sat
        if not sat:
            rr = g.r_pos_1_s2 + g.r_att_1_s2
            self.c1dot = tuple(k * abs(x) for k, x in zip(rr, S))
            gam = g.gamma_pos_1_m2 + g.gamma_att_s2_rad4
            self.rhodot = tuple(-k * x * reg for k, x, reg in zip(gam, S, (*s.vel_w_m_s, *w)))
            self.bdot = tuple(k * x for k, x in zip(g.gamma_b_pos_1_s2 + g.gamma_b_att_1_s2, S))
        self.c1, self.rho, self.b = c1, rho, b
        return self.record(u1, u2, u3, u4, rates, end[0], end[3], r.yaw_rad,
                           Diagnostics(tuple(S), c1, rho, sat, False, b))


class PlainPID(_Plain):
    def set_gains(self, g):
        self.g = g

    def reset_law(self):
        self.vi = self.ri = (0.0, 0.0, 0.0)
        self.prev = None
        self.dv = (0.0,) * 6

    def update(self, s, r, dt):
        ok, dt = self.common(s, r, dt)
        if not ok:
            return self.hold()
        g, m = self.g, self.model
        phi, th, psi = s.euler_rad
        omega = body_rates(phi, th, *s.euler_rate_rad_s)
        meas = (*s.vel_w_m_s, *omega)
        if self.prev is None:
            dv = (0.0,) * 6
        else:  # first-order low-pass of the measured derivatives
            a = math.exp(-2.0 * math.pi * g.d_lpf_hz * dt)
            b = (1.0 - a) / dt
            dv = tuple(a * f + b * (x - o) for f, x, o in zip(self.dv, meas, self.prev))
        vs = [vd + kp * (pd - p) for vd, kp, pd, p in zip(r.vel_w_m_s, g.pos_p_1_s, r.pos_w_m, s.pos_w_m)]
        vs[2] = project(vs[2], -g.vel_max_z_m_s, g.vel_max_z_m_s)
        h2 = vs[0] * vs[0] + vs[1] * vs[1]
        if h2 > g.vel_max_xy_m_s * g.vel_max_xy_m_s:
            k = g.vel_max_xy_m_s / math.sqrt(h2)
            vs[0] *= k
            vs[1] *= k
        ev = [a - b for a, b in zip(vs, s.vel_w_m_s)]
        acc = [ad + kv * e + i - kd * d for ad, kv, e, i, kd, d in
               zip(r.acc_w_m_s2, g.vel_p_1_s, ev, self.vi, g.vel_d, dv)]
        u1, phi_r, th_r, sat = self.thrust(acc, r.yaw_rad)
        phid, dphid, ddphid, thd, dthd, ddthd = self.filter.update(phi_r, th_r, dt)
        ea = (phid - phi, thd - th, wrap_pi(r.yaw_rad - psi))
        sp = [d + k * e for d, k, e in zip((dphid, dthd, r.yaw_rate_rad_s), g.att_p_1_s, ea)]
        rates = body_rates(phi, th, *sp)
        rates = tuple(project(w, -lim, lim) for w, lim in zip(rates, g.rate_max_rad_s))
        ff = body_rates(phi, th, ddphid, ddthd, r.yaw_acc_rad_s2)
        er = [a - b for a, b in zip(rates, omega)]
        u = [inertia * (kp * e + i - kd * d + kf * f) for inertia, kp, e, i, kd, d, kf, f in
             zip(m.inertia, g.rate_p_1_s, er, self.ri, g.rate_d, dv[3:], g.rate_ff, ff)]
        done = self.finish(u1, *u, rates, phid, thd, r.yaw_rad, sat)
        if done is None:
            return self.hold()
        u4, sat = done
        if not sat:  # anti-windup
            lim = g.vel_int_max_m_s2
            self.vi = tuple(project(i + k * e * dt, -lim, lim) for i, k, e in zip(self.vi, g.vel_i_1_s2, ev))
            lim = g.rate_int_max_rad_s2
            self.ri = tuple(project(i + k * e * dt, -lim, lim) for i, k, e in zip(self.ri, g.rate_i_1_s2, er))
        self.dv, self.prev = dv, meas
        return self.record(u1, u[0], u[1], u4, rates, phid, thd, r.yaw_rad, Diagnostics(saturated=sat))


PLAIN = {"bsc": PlainBSC, "absmc": PlainABSMC, "absmc-ext": PlainABSMCExt,
         "absmc-bias": PlainABSMCBias, "pid": PlainPID}


def _random_inputs(n: int, seed: int = 1):
    """Errors near zero, a fifth of them 50x larger (limits, saturation), exact zeros and
    negative zeros, non-finite and absurd (1e200) inputs, and odd dt values."""
    rng = random.Random(seed)
    u = rng.uniform
    out = []
    for k in range(n):
        r = Reference((u(-2, 2), u(-2, 2), u(-2, 2)), (u(-1, 1), u(-1, 1), u(-1, 1)),
                      (u(-2, 2), u(-2, 2), u(-2, 2)), (0.0, 0.0, 0.0), u(-4, 4), u(-1, 1), u(-1, 1))
        sc = 50.0 if rng.random() < 0.2 else 1.0
        p, v = r.pos_w_m, r.vel_w_m_s
        s = State(tuple(q + u(-0.05, 0.05) * sc for q in p), tuple(q + u(-0.1, 0.1) * sc for q in v),
                  (u(-0.05, 0.05) * sc ** 0.5, u(-0.05, 0.05) * sc ** 0.5, r.yaw_rad + u(-0.02, 0.02) * sc),
                  (u(-0.2, 0.2) * sc, u(-0.2, 0.2) * sc, r.yaw_rate_rad_s + u(-0.05, 0.05) * sc))
        roll = rng.random()
        if roll < 0.03:  # exactly at the reference: zero errors, zero rates, signed zeros
            z = rng.choice((0.0, -0.0))
            s = State(r.pos_w_m, r.vel_w_m_s, (z, -z, r.yaw_rad), (z, z, r.yaw_rate_rad_s))
        elif roll < 0.05 or k % 100 == 0 and roll < 0.5:  # also first updates after a reset
            s = dataclasses.replace(s, pos_w_m=(math.nan, 0.0, 0.0))
        elif roll < 0.06:
            r = dataclasses.replace(r, yaw_rad=math.inf)
        elif roll < 0.07:
            s = State((1e200, -1e200, 1e200), (1e200, 1e200, -1e200), (0.1, 0.1, 0.1), (1e160,) * 3)
        dt = rng.choice((1e-3, 1e-3, 1e-3, 1e-3, 4e-3, 0.0, -1.0, 0.05, 2e-4, math.nan))
        out.append((s, r, dt))
    return out


def _swapped(gains):
    """Other gains of the same kind (tighter estimate bounds, other P gains), for set_gains."""
    if isinstance(gains, controllers.AbsmcGains):
        kw = dict(c1_max_pos_m_s2=(0.7,) * 3, c0_pos_1_s=(2.5,) * 3)
        if isinstance(gains, controllers.AbsmcExtGains):
            kw.update(rho_max_pos_1_s=0.05, rho_max_att_1_rad=0.3)
        if isinstance(gains, controllers.AbsmcBiasGains):
            kw.update(bias_max_pos_m_s2=(0.02, 0.3, 0.01), bias_max_att_rad_s2=(0.05, 0.0, 0.1))
        return dataclasses.replace(gains, **kw)
    if isinstance(gains, controllers.PidGains):
        return dataclasses.replace(gains, vel_p_1_s=(3.0, 3.0, 5.0), rate_max_rad_s=(3.0, 3.0, 1.5),
                                   d_lpf_hz=20.0, vel_d=(0.1, 0.1, 0.0))
    return dataclasses.replace(gains, a0_pos_1_s=(2.5,) * 3)


def _same(a, b) -> bool:
    return repr(a) == repr(b)  # repr keeps every bit of a float, and the sign of zero


# the laws beyond the paper's family with no plain twin here (se3 and after) are checked
# against their equations in their own test files (tests/test_se3.py, ...)
VARIANTS = [(n, None) for n in controllers.NAMES if n in PLAIN] + [
    ("absmc", controllers.AbsmcGains(switch="sign")),
    ("absmc-ext", controllers.AbsmcExtGains(switch="sign", sign_in_position=True)),
    ("absmc-bias", controllers.AbsmcBiasGains(switch="sign", sign_in_position=True)),
    ("absmc-bias", controllers.AbsmcBiasGains(filter_read_at=1.0)),
    ("absmc-bias", controllers.AbsmcBiasGains(filter_read_at=0.3))]


# The autopilot allocates (rate setpoints on a real vehicle): no rotor range to cut or flag.
ALLOCATED = dataclasses.replace(MODEL, rotor_limits=False)


@pytest.mark.parametrize("model", [MODEL, ALLOCATED], ids=["rotors", "allocated"])
@pytest.mark.parametrize("name, gains", VARIANTS)
def test_fast_update_equals_the_plain_law_bit_for_bit(name, gains, model):
    fast = make_controller(name, model, gains)
    plain = PLAIN[name](model, fast.gains)
    seen = {"held": 0, "raised": 0, "free": 0}
    for k, (s, r, dt) in enumerate(_random_inputs(3000)):
        if k == 1500:
            fast.set_gains(_swapped(fast.gains))
            plain.set_gains(fast.gains)
        if k % 100 == 0:
            fast.reset()
            plain.reset()
        try:
            want = plain.update(s, r, dt)
        except NonFiniteInput:
            with pytest.raises(NonFiniteInput):
                fast.update(s, r, dt)
            seen["raised"] += 1
            continue
        got = fast.update(s, r, dt)
        assert _same(got, want), (k, got, want)
        st = fast.status
        xp, vp, xt, vt = plain.filter.state
        assert _same((st.filter_euler_rad, st.filter_rate_rad_s), ((xp, xt), (vp, vt))), k
        assert _same(st.omega_r_est_rad_s, plain.wr), k
        if name.startswith("absmc"):
            assert _same((fast.c1_hat, fast.rho), (plain.c1, plain.rho)), k
            z6 = (0.0,) * 6
            assert _same(st.c1_hat_dot, plain.c1dot if plain.adapting else z6), k
            if plain.extended:
                assert _same(st.rho_dot, plain.rhodot if plain.adapting else z6), k
            if name == "absmc-bias":
                assert _same((fast.bias, st.bias), (plain.b, plain.b)), k
                assert _same(st.bias_dot, plain.bdot if plain.adapting else z6), k
        if name == "pid":
            assert _same(st.integrators, plain.vi + plain.ri), k
        seen["held"] += got.diag.held
        seen["free"] += not got.diag.saturated
    seen["limit"], seen["rotor"] = plain.n_limit, plain.n_rotor
    if not model.rotor_limits:
        assert seen.pop("rotor") == 0, seen  # never cut, never flagged
    assert all(v >= 10 for v in seen.values()), seen  # every branch was taken


def test_plain_laws_fly_like_the_fast_ones_on_a_hover_sequence():
    """Smooth inputs (a slow drift towards hover), where the filter and the adaptive laws
    run long without limits acting: the two stay bit-identical there too."""
    for name, gains in VARIANTS:
        fast = make_controller(name, MODEL, gains)
        plain = PLAIN[name](MODEL, fast.gains)
        for k in range(2000):
            a = 0.3 * math.exp(-k / 500.0)
            s = State((a, -a, 1.0 + 0.5 * a), (0.2 * a, 0.1 * a, -a), (0.02 * a, -0.01 * a, 0.1 * a),
                      (0.05 * a, 0.02 * a, -0.03 * a))
            r = Reference((0.0, 0.0, 1.0))
            assert _same(fast.update(s, r, 1e-3), plain.update(s, r, 1e-3)), (name, k)
