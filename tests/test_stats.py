"""Constant-memory loop statistics (quadlink.base.stats) and the spin tuner of the real-time loop."""
from __future__ import annotations

import random
import statistics
import tracemalloc

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from quadlink.companion.offboard import Scheduler, SpinTuner, wait_until
from quadlink.base.stats import Distribution, Intervals, SlidingMin


def exact_rank(values, q):
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(min_value=0.0, max_value=50.0, allow_nan=False), min_size=1, max_size=400),
       st.sampled_from((0.0, 0.5, 0.9, 0.99, 1.0)))
def test_distribution_quantiles_are_within_two_percent_of_the_sorted_values(values, q):
    d = Distribution()
    for v in values:
        d.add(v)
    want = exact_rank(values, q)
    got = d.quantile(q)
    assert d.min == min(values) and d.max == max(values) and len(d) == len(values)
    if want < Distribution.LO_S:
        assert got <= Distribution.LO_S
    else:
        assert got == pytest.approx(want, rel=0.021)


def test_distribution_of_loop_lateness_like_values():
    rnd = random.Random(3)
    vals = [rnd.lognormvariate(-11.5, 1.2) for _ in range(20000)]  # ~10 us, long tail
    vals += [rnd.uniform(1e-3, 5e-3) for _ in range(100)]        # stalls
    d = Distribution()
    for v in vals:
        d.add(v)
    for q in (0.5, 0.99, 0.999):
        assert d.quantile(q) == pytest.approx(exact_rank(vals, q), rel=0.021)
    assert d.max == max(vals) and d.mean == pytest.approx(statistics.fmean(vals))


def test_distribution_ignores_nan_and_counts_negative_as_zero():
    d = Distribution()
    d.add(float("nan"))
    assert len(d) == 0 and d.quantile(0.5) is None
    d.add(-1e-6)
    d.add(2e-6)
    assert len(d) == 2 and d.min == -1e-6 and d.quantile(0.0) == -1e-6


def test_intervals_rate_and_jitter_match_the_direct_computation():
    rnd = random.Random(5)
    t, ts = 0.0, []
    for _ in range(5000):
        t += 0.004 + rnd.gauss(0.0, 1e-4)
        ts.append(t)
    iv = Intervals()
    for x in ts:
        iv.add(x)
    gaps = [b - a for a, b in zip(ts, ts[1:])]
    assert iv.rate_hz == pytest.approx((len(ts) - 1) / (ts[-1] - ts[0]), rel=1e-12)
    assert iv.jitter_s == pytest.approx(statistics.pstdev(gaps), rel=1e-9)
    assert Intervals().rate_hz is None and Intervals().jitter_s is None


@settings(max_examples=80, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 0.5), st.floats(-5.0, 5.0)), min_size=1, max_size=200),
       st.floats(0.1, 3.0))
def test_sliding_min_equals_the_brute_force_minimum_of_the_window(steps, window):
    sm = SlidingMin(window)
    t, seen = 0.0, []
    for dt, v in steps:
        t += dt
        sm.add(t, v)
        seen.append((t, v))
        assert sm.value == min(x for tt, x in seen if tt >= t - window)


def test_scheduler_statistics_do_not_grow_with_the_flight():
    """An hour at 250 Hz used to keep 2 x 900 000 floats (14 MB); now a fixed few kB."""
    s = Scheduler(0.004, 0.0)
    for k in range(2000):
        s.tick(s.deadline + 1e-5)
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    for k in range(100_000):
        s.tick(s.deadline + 1e-5 * (k % 7))
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(d.size_diff for d in after.compare_to(before, "filename"))
    assert grown < 20_000, f"{grown} bytes over 100 000 ticks"
    st_ = s.stats()
    assert st_["ticks"] == 102_000 and st_["achieved_hz"] == pytest.approx(250.0, rel=1e-4)
    assert st_["lateness_max_ms"] == pytest.approx(0.06)


def test_spin_tuner_learns_the_overshoot_and_stays_in_its_limits():
    t = SpinTuner()
    assert t.spin_s == SpinTuner.INITIAL_S
    rnd = random.Random(1)
    for _ in range(300):
        t.add(rnd.uniform(10e-6, 30e-6))
    assert 30e-6 <= t.spin_s <= 30e-6 + SpinTuner.MARGIN_S + 1e-9
    for _ in range(300):
        t.add(5e-3)  # a machine whose waits wake 5 ms late: spin no longer than MAX_S
    assert t.spin_s == SpinTuner.MAX_S
    for _ in range(300):
        t.add(0.0)
    assert t.spin_s == SpinTuner.MIN_S


def test_wait_until_feeds_timed_out_waits_to_the_tuner_on_a_fake_clock():
    clock_t = [0.0]
    tuner = SpinTuner()
    tuner.spin_s = 1e-4

    def clock():  # reading the clock takes 1 us, so the spin ends
        clock_t[0] += 1e-6
        return clock_t[0]

    def wait(dt):  # every wait wakes 40 us late and reports a timeout
        clock_t[0] += dt + 4e-5
        return False

    seen = []
    tuner.add = seen.append
    wait_until(0.01, clock, wait, None, tuner=tuner)
    assert len(seen) == 1 and seen[0] == pytest.approx(4e-5 + 1e-6)
    assert clock_t[0] >= 0.01


def test_distribution_takes_huge_and_infinite_values_in_its_top_bin():
    d = Distribution()
    for v in (1e-3, 1e3, float("inf")):
        d.add(v)
    assert len(d) == 3 and d.max == float("inf") and d.quantile(1.0) == float("inf")
    assert d.counts[Distribution.N_BINS] == 2
