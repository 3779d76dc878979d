"""The integral trim around the law (quadlink.companion.trim): it integrates the error it is
fed, holds where it must, and only ever moves the reference's position."""
from __future__ import annotations

import math

import pytest

from controllers.types import Reference
from quadlink.companion.trim import TrackIntegral

REF = Reference(pos_w_m=(1.0, 2.0, 3.0), vel_w_m_s=(0.1, 0.2, 0.3), acc_w_m_s2=(0.0, 0.0, -0.1), yaw_rad=0.4)


def feed(trim, offset, seconds, rate_hz=100.0, t0=0.0, saturated=False):
    n = int(round(seconds * rate_hz))
    for i in range(n + 1):
        pos = tuple(r + o for r, o in zip(REF.pos_w_m, offset))
        trim.update(t0 + i / rate_hz, pos, REF, saturated)


def test_a_steady_offset_is_integrated_against_its_sign():
    trim = TrackIntegral(0.5)
    feed(trim, (0.01, -0.02, 0.0), 1.0)
    assert trim.delta == pytest.approx((-0.005, 0.01, 0.0), rel=1e-9, abs=1e-12)


def test_the_law_is_given_only_a_shifted_position():
    trim = TrackIntegral(0.5)
    feed(trim, (0.02, 0.0, -0.04), 2.0)
    shifted = trim.apply(REF)
    assert shifted.pos_w_m == pytest.approx(tuple(p + d for p, d in zip(REF.pos_w_m, trim.delta)))
    assert shifted.pos_w_m != REF.pos_w_m
    assert (shifted.vel_w_m_s, shifted.acc_w_m_s2, shifted.yaw_rad) == (REF.vel_w_m_s, REF.acc_w_m_s2, REF.yaw_rad)


def test_a_push_the_inner_loop_cannot_remove_is_removed_around_it():
    """A proportional loop p_dot = c0 (p_ref' - p) + d settles d / c0 off; with the trim it
    settles on the reference."""
    c0, d, dt = 2.0, (0.05, -0.03, 0.01), 0.01
    for ki, expect_offset in ((None, True), (0.5, False)):
        trim = TrackIntegral(ki) if ki else None
        p = list(REF.pos_w_m)
        for i in range(3000):  # 30 s
            r = trim.apply(REF).pos_w_m if trim else REF.pos_w_m
            p = [pi + dt * (c0 * (ri - pi) + di) for pi, ri, di in zip(p, r, d)]
            if trim:
                trim.update(i * dt, p, REF, False)
        off = max(abs(pi - ri) for pi, ri in zip(p, REF.pos_w_m))
        if expect_offset:
            assert off == pytest.approx(max(abs(v) for v in d) / c0, rel=1e-3)
        else:
            assert off < 1e-5


def test_repeated_reordered_and_late_samples_change_nothing():
    trim = TrackIntegral(1.0)
    feed(trim, (0.1, 0.0, 0.0), 0.5)
    before = trim.delta
    pos = (REF.pos_w_m[0] + 0.1, *REF.pos_w_m[1:])
    trim.update(0.5, pos, REF, False)  # the same sample again
    trim.update(0.3, pos, REF, False)  # an older one
    assert trim.delta == before
    trim.update(2.0, pos, REF, False)  # after a 1.5 s gap: restart the clock only
    assert trim.delta == before
    trim.update(2.01, pos, REF, False)
    assert trim.delta[0] == pytest.approx(before[0] - 1.0 * 0.01 * 0.1)


def test_it_holds_while_saturated_or_far_off_and_is_clamped():
    trim = TrackIntegral(1.0, limit_m=0.05, window_m=0.3)
    feed(trim, (0.1, 0.0, 0.0), 1.0, saturated=True)
    assert trim.delta == (0.0, 0.0, 0.0) and trim.held_ticks == 100
    feed(trim, (0.4, 0.0, 0.0), 1.0, t0=2.0)  # outside the window: the law's transient
    assert trim.delta == (0.0, 0.0, 0.0)
    feed(trim, (0.2, -0.2, 0.0), 5.0, t0=4.0)
    assert trim.delta == pytest.approx((-0.05, 0.05, 0.0))


def test_non_finite_input_is_ignored_and_bad_gains_refused():
    trim = TrackIntegral(0.5)
    feed(trim, (0.01, 0.0, 0.0), 0.1)
    before = trim.delta
    trim.update(0.2, (math.nan, 2.0, 3.0), REF, False)
    trim.update(math.inf, REF.pos_w_m, REF, False)
    assert trim.delta == before
    trim.update(0.21, (1.01, 2.0, 3.0), REF, False)  # the clock was not moved by the bad samples
    assert trim.delta[0] < before[0]
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="ki"):
            TrackIntegral(bad)
