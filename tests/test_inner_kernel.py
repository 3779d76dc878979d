"""The vehicle's compiled rate loop and derivative filters (sim_bridge.inner_kernel) against
the plain formulas they replaced, over random sequences: the same floats."""
from __future__ import annotations

import math
import random

import numpy as np

from quadlink.base import frames
from sim_bridge import inner_kernel as IK
from sim_bridge.inner import RateControl


class PlainDerivatives:
    def __init__(self):
        self.prev_rate = self.prev_vel = None
        self.ang_acc = self.vel_dot = (0.0, 0.0, 0.0)

    def update(self, x, dt, fc):
        rate = frames.euler_rates_to_body_rates((x[6], x[7], x[8]), (x[9], x[10], x[11]))
        vel = (x[3], x[4], x[5])
        a = 1.0 if fc <= 0.0 else dt / (dt + 1.0 / (2.0 * math.pi * fc))
        if self.prev_rate is not None:
            self.ang_acc = tuple(f + a * ((r - p) / dt - f) for f, r, p in zip(self.ang_acc, rate, self.prev_rate))
        self.prev_rate = rate
        av = dt / (dt + 1.0 / (2.0 * math.pi * 5.0))
        if self.prev_vel is not None:
            self.vel_dot = tuple(f + av * ((v - p) / dt - f) for f, v, p in zip(self.vel_dot, vel, self.prev_vel))
        self.prev_vel = vel
        return rate


def plain_rate(p, i, d, ff, lim, integral, rate, sp, acc, dt, frozen):
    out = []
    for k in range(3):
        e = sp[k] - rate[k]
        out.append(p[k] * e + integral[k] - d[k] * acc[k] + ff[k] * sp[k])
        if not frozen:
            f = e / math.radians(400.0)
            f = max(0.0, 1.0 - f * f)
            v = integral[k] + f * i[k] * e * dt
            if math.isfinite(v):
                integral[k] = min(max(v, -lim[k]), lim[k])
    return tuple(out)


def test_compiled_derivative_filters_equal_the_plain_ones():
    rng = random.Random(3)
    plain, st = PlainDerivatives(), np.zeros(IK.N_ST)
    for k in range(2000):
        x = tuple(rng.uniform(-2, 2) for _ in range(12))
        dt = rng.choice((4e-3, 1e-3, 1e-4))
        fc = rng.choice((30.0, 0.0, 80.0))
        assert IK.filter_derivatives(x, dt, fc, st) == plain.update(x, dt, fc), k
        assert tuple(st[IK.ST_ANG_ACC:IK.ST_ANG_ACC + 3]) == plain.ang_acc, k
        assert tuple(st[IK.ST_VEL_DOT:IK.ST_VEL_DOT + 3]) == plain.vel_dot, k


def test_compiled_rate_loop_equals_the_plain_one_with_its_integrator():
    rng = random.Random(5)
    gains = ((0.15, 0.15, 0.6), (0.2, 0.2, 0.2), (0.003, 0.003, 0.0), (0.0, 0.1, 0.0), (0.3, 0.3, 0.1))
    rc = RateControl()
    rc.set_gains(*gains)
    integral = [0.0, 0.0, 0.0]
    moved = False
    for k in range(3000):
        rate = tuple(rng.uniform(-3, 3) for _ in range(3))
        sp = tuple(rng.uniform(-8, 8) for _ in range(3))
        acc = tuple(rng.uniform(-50, 50) for _ in range(3))
        if k % 97 == 0:
            sp = (math.nan, 0.0, 1e308)
        landed, saturated = rng.random() < 0.1, rng.random() < 0.1
        got = rc.update(rate, sp, acc, 4e-3, landed, saturated)
        want = plain_rate(*gains, integral, rate, sp, acc, 4e-3, landed or saturated)
        assert repr(got) == repr(want), k
        assert rc.integral == integral, k
        moved |= any(integral)
    assert moved  # the integrator ran, not only the frozen branch
