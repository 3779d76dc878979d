"""A cascaded PID baseline in PX4's style (mc_pos_control PositionControl, mc_att_control
AttitudeControl, lib/rate_control RateControl), producing the same Command as the paper's laws.
It is not in the paper: it is the yardstick a PX4 user would compare against.

    position P      v_sp = v_d + Kp_pos (p_d - p)           (horizontal norm and |v_z| limited)
    velocity PID    a_sp = a_d + Kp_vel (v_sp - v) + int Ki_vel (v_sp - v) - Kd_vel dv/dt
    thrust/attitude u1, phi_d, theta_d from a_sp by eqs. 10 and 20 (tilt and thrust limited),
                    phi_d, theta_d through the command filter (its rates are the feed-forward)
    attitude P      eta_dot_sp = eta_dot_d + Kp_att (eta_d - eta), omega_sp = W(eta) eta_dot_sp
                    (body-rate setpoint, each axis limited to rate_max)
    rate PID + FF   tau = I (Kp_rate (omega_sp - omega) + int Ki_rate (...) - Kd_rate domega/dt
                    + ff_rate domega_d/dt),  omega = W(eta) eta_dot, domega_d/dt = W(eta) eta_dd_d

No model knowledge beyond mass, inertia and the rotor mixing (no drag or gyroscopic
compensation). Integrators stop while thrust, tilt, yaw or a rotor is saturated (PX4's
anti-windup) and are clamped to limits.
The measured-derivative terms use a first-order low-pass at d_lpf_hz, as PX4 filters D.
Gains are in physical units: velocity and rate P are bandwidths [1/s], I in [1/s^2].
"""
from __future__ import annotations

from dataclasses import dataclass
from math import atan, cos, exp, isfinite, pi, sin, sqrt

from .common import (DIAG_OK, DIAG_SAT, DT_MAX_S, DT_MIN_S, ControllerBase, ControllerStatus,
                     new_command, thrust_and_angles, wrap_pi)
from .params import ModelParams
from .types import Command, Reference, State


def _check3(name: str, v, allow_zero: bool) -> None:
    ok = len(v) == 3 and all(isinstance(x, (int, float)) and isfinite(x)
                             and (x >= 0.0 if allow_zero else x > 0.0) for x in v)
    if not ok:
        raise ValueError(f"{name} must be three {'non-negative' if allow_zero else 'positive'} finite numbers, not {v!r}")


@dataclass(frozen=True, slots=True)
class PidGains:
    """Per-axis gains, (x, y, z) for position/velocity and (roll, pitch, yaw) for attitude
    and body rates."""

    pos_p_1_s: tuple = (1.5, 1.5, 1.5)
    vel_p_1_s: tuple = (4.0, 4.0, 6.0)
    vel_i_1_s2: tuple = (2.0, 2.0, 4.0)
    vel_d: tuple = (0.0, 0.0, 0.0)
    vel_int_max_m_s2: float = 3.0
    vel_max_xy_m_s: float = 3.0
    vel_max_z_m_s: float = 2.0
    att_p_1_s: tuple = (12.0, 12.0, 5.0)
    rate_max_rad_s: tuple = (4.0, 4.0, 2.0)
    rate_p_1_s: tuple = (60.0, 60.0, 25.0)
    rate_i_1_s2: tuple = (100.0, 100.0, 30.0)
    rate_d: tuple = (0.0, 0.0, 0.0)
    rate_ff: tuple = (1.0, 1.0, 1.0)
    rate_int_max_rad_s2: float = 20.0
    d_lpf_hz: float = 30.0
    filter_wn_rad_s: float = 50.0

    def __post_init__(self):
        for n in ("pos_p_1_s", "vel_p_1_s", "att_p_1_s", "rate_p_1_s", "rate_max_rad_s"):
            _check3(n, getattr(self, n), allow_zero=False)
        for n in ("vel_i_1_s2", "vel_d", "rate_i_1_s2", "rate_d", "rate_ff"):
            _check3(n, getattr(self, n), allow_zero=True)
        for n in ("vel_int_max_m_s2", "vel_max_xy_m_s", "vel_max_z_m_s", "rate_int_max_rad_s2",
                  "d_lpf_hz", "filter_wn_rad_s"):
            v = getattr(self, n)
            if not (isinstance(v, (int, float)) and v > 0.0 and isfinite(v)):
                raise ValueError(f"{n} must be a positive finite number, not {v!r}")


class PID(ControllerBase):
    """Cascaded P / PID / P / PID controller in PX4's structure (see module docstring)."""

    name = "pid"

    def __init__(self, model: ModelParams, gains: PidGains | None = None):
        gains = PidGains() if gains is None else gains
        if not isinstance(gains, PidGains):
            raise TypeError(f"PID needs PidGains, not {type(gains).__name__}")
        super().__init__(model, gains)
        self.set_gains(gains)
        self._reset_law()

    def set_gains(self, gains: PidGains) -> None:
        """Swap gains (PX4 style setter); integrators are kept. The command filter's frequency
        is fixed at construction."""
        if not isinstance(gains, PidGains):
            raise TypeError(f"PID needs PidGains, not {type(gains).__name__}")
        self.gains = g = gains
        # the gains as the update path uses them, unpacked in one go (negated limits included)
        zmax, xymax = g.vel_max_z_m_s, g.vel_max_xy_m_s
        self._pv = g.pos_p_1_s + g.vel_p_1_s + g.vel_d + (zmax, -zmax, xymax, xymax * xymax)
        self._pa = g.att_p_1_s + g.rate_max_rad_s + tuple(-v for v in g.rate_max_rad_s) + \
            g.rate_p_1_s + g.rate_d + g.rate_ff
        vlim, rlim = g.vel_int_max_m_s2, g.rate_int_max_rad_s2
        self._pi = g.vel_i_1_s2 + (vlim, -vlim) + g.rate_i_1_s2 + (rlim, -rlim)
        self._lpf = (-1.0, 0.0, 0.0, -2.0 * pi * g.d_lpf_hz)  # dt, alpha, (1 - alpha) / dt, -2 pi f

    def _reset_law(self) -> None:
        self._vi = (0.0, 0.0, 0.0)  # velocity integrators [m/s^2]
        self._ri = (0.0, 0.0, 0.0)  # rate integrators [rad/s^2]
        self._prev = None  # (vx, vy, vz, p, q, r) at the last update
        self._dv = (0.0,) * 6  # low-passed (dv/dt, domega/dt)

    @property
    def status(self) -> ControllerStatus:
        return ControllerStatus(**self._status_common(), integrators=tuple(self._vi) + tuple(self._ri))

    def update(self, state: State, reference: Reference, dt: float) -> Command:
        """One control step: state and reference at this instant, dt [s] since the last."""
        x, y, z = state.pos_w_m
        vx, vy, vz = state.vel_w_m_s
        phi, th, psi = state.euler_rad
        dphi, dth, dpsi = state.euler_rate_rad_s
        xd, yd, zd = reference.pos_w_m
        vxd, vyd, vzd = reference.vel_w_m_s
        axd, ayd, azd = reference.acc_w_m_s2
        psid = reference.yaw_rad
        dpsid = reference.yaw_rate_rad_s
        ddpsid = reference.yaw_acc_rad_s2
        if not isfinite(x + y + z + vx + vy + vz + phi + th + psi + dphi + dth + dpsi + xd + yd + zd
                        + vxd + vyd + vzd + axd + ayd + azd + psid + dpsid + ddpsid):
            return self._hold(state, reference)
        if not dt >= DT_MIN_S:  # clamp_dt, written out (as are the common cases of
            dt = DT_MIN_S       # thrust_and_angles and wrap_pi below: calls cost here)
        elif dt > DT_MAX_S:
            dt = DT_MAX_S

        # measured body rates omega = W(eta) eta_dot
        sf, cf = sin(phi), cos(phi)
        st, ct = sin(th), cos(th)
        wp = dphi - st * dpsi
        wq = cf * dth + sf * ct * dpsi
        wrr = -sf * dth + cf * ct * dpsi

        # low-passed measured derivatives for the D terms
        lpf_dt, a, b, w2pi = self._lpf
        if dt != lpf_dt:
            a = exp(w2pi * dt)
            b = (1.0 - a) / dt
            self._lpf = (dt, a, b, w2pi)
        prev = self._prev
        if prev is None:
            dvx = dvy = dvz = dwp = dwq = dwr = 0.0
        else:
            ox, oy, oz, op, oq, orr = prev
            fx, fy, fz, fp_, fq_, fr_ = self._dv
            dvx = a * fx + b * (vx - ox)
            dvy = a * fy + b * (vy - oy)
            dvz = a * fz + b * (vz - oz)
            dwp = a * fp_ + b * (wp - op)
            dwq = a * fq_ + b * (wq - oq)
            dwr = a * fr_ + b * (wrr - orr)

        # position P -> velocity setpoint (PX4: feed-forward plus P, then limited)
        kpx, kpy, kpz, kvx, kvy, kvz, kdx, kdy, kdz, zmax, nzmax, xymax, xymax2 = self._pv
        vsx = vxd + kpx * (xd - x)
        vsy = vyd + kpy * (yd - y)
        vsz = vzd + kpz * (zd - z)
        vsz = nzmax if vsz < nzmax else zmax if vsz > zmax else vsz
        h2 = vsx * vsx + vsy * vsy
        if h2 > xymax2:
            k = xymax / sqrt(h2)
            vsx *= k
            vsy *= k

        # velocity PID with acceleration feed-forward
        evx, evy, evz = vsx - vx, vsy - vy, vsz - vz
        vix, viy, viz = self._vi
        asx = axd + kvx * evx + vix - kdx * dvx
        asy = ayd + kvy * evy + viy - kdy * dvy
        asz = azd + kvz * evz + viz - kdz * dvz
        m, g_, tmax, ttilt, ix, iy, iz, _, _, _, _, _ = self._k  # (no drift terms in PID)
        w_min, a2_max = self._limits
        w = asz + g_
        h2 = asx * asx + asy * asy
        h_max = w * ttilt
        a2 = h2 + w * w
        if w < w_min or h2 > h_max * h_max or a2 > a2_max:
            u1, phi_r, th_r, sat = thrust_and_angles(asx, asy, asz, psid, m, g_, tmax, ttilt)
        else:  # no limit acts: thrust_and_angles' own arithmetic
            sat = False
            cp = cos(psid)
            sp = sin(psid)
            th_r = atan((asx * cp + asy * sp) / w)
            phi_r = atan(cos(th_r) * (asx * sp - asy * cp) / w)
            u1 = m * sqrt(a2)
        # command filter on (phi_d, theta_d): CommandFilter.update written out; its new state
        # is stored only once the command is known to be finite (no undo needed)
        fs = self._fs
        if fs is None:  # first sample: at rest on its input
            phid, dphid, ddphid, thd, dthd, ddthd = phi_r, 0.0, 0.0, th_r, 0.0, 0.0
        else:
            fdt, ewt, wdt, wn, nwn = self._fk
            if dt != fdt:
                ewt, wdt = self._filter_constants(dt)
            xp, vp, xt, vt = fs
            e0 = xp - phi_r
            b = vp + wn * e0
            e1 = (e0 + b * dt) * ewt
            dphid = (vp - wdt * b) * ewt
            e0 = xt - th_r
            b = vt + wn * e0
            e2 = (e0 + b * dt) * ewt
            dthd = (vt - wdt * b) * ewt
            phid = phi_r + e1
            thd = th_r + e2
            ddphid = nwn * (wn * e1 + 2.0 * dphid)
            ddthd = nwn * (wn * e2 + 2.0 * dthd)

        # attitude P -> body-rate setpoint
        kaf, kat, kas, lp, lq, lr, nlp, nlq, nlr, kp_, kq_, kr_, dp_, dq_, dr_, ffp, ffq, ffr = self._pa
        ef = phid - phi
        et = thd - th
        es = psid - psi
        if not -pi <= es < pi:
            es = wrap_pi(es)
        rf = dphid + kaf * ef
        rt = dthd + kat * et
        rs = dpsid + kas * es
        p = rf - st * rs
        p = nlp if p < nlp else lp if p > lp else p
        q = cf * rt + sf * ct * rs
        q = nlq if q < nlq else lq if q > lq else q
        r = cf * ct * rs - sf * rt
        r = nlr if r < nlr else lr if r > lr else r
        # angular-acceleration feed-forward W(eta) eta_dd_d (the W_dot eta_dot part is dropped)
        fp = ddphid - st * ddpsid
        fq = cf * ddthd + sf * ct * ddpsid
        fr = -sf * ddthd + cf * ct * ddpsid

        # rate PID + feed-forward -> moments
        rip, riq, rir = self._ri
        ep, eq, er = p - wp, q - wq, r - wrr
        u2 = ix * (kp_ * ep + rip - dp_ * dwp + ffp * fp)
        u3 = iy * (kq_ * eq + riq - dq_ * dwq + ffq * fq)
        u4 = iz * (kr_ * er + rir - dr_ * dwr + ffr * fr)

        if not isfinite(u1 + u2 + u3 + u4 + p + q + r + phid + thd):
            return self._hold(state, reference, "command")  # finite but absurd inputs overflowed

        # yaw gives way first, then omega_r for the next update: RotorModel.shape written out
        ikp, ikl, icd, top, top4 = self._rk
        a = u1 * ikp
        b = u2 * ikl
        c = u3 * ikl
        d = u4 * icd
        ab2 = 2.0 * (b if b > 0.0 else -b)
        ac2 = 2.0 * (c if c > 0.0 else -c)
        lo = a + ac2 - top4
        lo2 = ab2 - a
        if lo2 > lo:
            lo = lo2
        hi = a - ac2
        hi2 = top4 - a - ab2
        if hi2 < hi:
            hi = hi2
        if not lo <= d <= hi:
            sat = True
            d = (lo if d < lo else hi) if lo <= hi else 0.5 * (lo + hi)
            u4 = d / icd
        s24 = 0.5 * (a + d)
        s13 = 0.5 * (a - d)
        w1 = 0.5 * (s13 - c)
        w2 = 0.5 * (s24 - b)
        w3 = 0.5 * (s13 + c)
        w4 = 0.5 * (s24 + b)
        if (w1 < 0.0 or w1 > top or w2 < 0.0 or w2 > top
                or w3 < 0.0 or w3 > top or w4 < 0.0 or w4 > top):
            sat = True  # a rotor out of range: clipped as the vehicle's mixer does
            w1 = 0.0 if w1 < 0.0 else top if w1 > top else w1
            w2 = 0.0 if w2 < 0.0 else top if w2 > top else w2
            w3 = 0.0 if w3 < 0.0 else top if w3 > top else w3
            w4 = 0.0 if w4 < 0.0 else top if w4 > top else w4
        wr = sqrt(w1) - sqrt(w2) + sqrt(w3) - sqrt(w4)
        if not isfinite(u4 + wr):  # absurd moments overflowed in the rotor model
            return self._hold(state, reference, "command")
        if not sat:  # anti-windup: integrate only on commands the vehicle can follow
            ivx, ivy, ivz, vlim, nvlim, irp, irq, irr, rlim, nrlim = self._pi
            vix += ivx * evx * dt
            viy += ivy * evy * dt
            viz += ivz * evz * dt
            self._vi = (nvlim if vix < nvlim else vlim if vix > vlim else vix,
                        nvlim if viy < nvlim else vlim if viy > vlim else viy,
                        nvlim if viz < nvlim else vlim if viz > vlim else viz)
            rip += irp * ep * dt
            riq += irq * eq * dt
            rir += irr * er * dt
            self._ri = (nrlim if rip < nrlim else rlim if rip > rlim else rip,
                        nrlim if riq < nrlim else rlim if riq > rlim else riq,
                        nrlim if rir < nrlim else rlim if rir > rlim else rir)
        self._dv = (dvx, dvy, dvz, dwp, dwq, dwr)
        self._prev = (vx, vy, vz, wp, wq, wrr)
        cmd = new_command(u1, (u2, u3, u4), (phid, thd, psid), (p, q, r), DIAG_SAT if sat else DIAG_OK)
        self._fs = (phid, dphid, thd, dthd)
        self._wr = wr
        self._last = cmd
        self._sat = sat
        self._held = False
        self._dt = dt
        self._updates += 1
        return cmd
