"""The relay releases each delayed datagram at its due time over real UDP: never early, and
late only by what the machine's scheduling adds, not by the relay itself.

Why the bounds are on the relay's own share and not on what the receiver sees: see
`check_release_timing` and docs/reliability.md ("Release timing").
"""
import random
import struct
import threading
import time

import pytest

from quadlink.mavlink.relay import FaultSpec, TO_VEHICLE
from test_relay import ends, pipeline, relay_to, send_paced  # noqa: F401 (ends: the fixture)


def drawn_delays_ms(faults, seed, n, direction=TO_VEHICLE):
    """The delay the relay drew for each of its first n datagrams: the same seeded RNG, four
    draws a datagram, the last one the delay's (faults.py), replayed here without the
    pipeline so that a wrong deadline in it cannot hide in the expectation."""
    rng = random.Random(f"quadlink-relay/{seed}/{direction}")
    out = []
    for _ in range(n):
        u_delay = [rng.random() for _ in range(4)][3]
        out.append(max(0.0, faults.delay_ms + (2.0 * u_delay - 1.0) * faults.jitter_ms))
    return out


def delayed_over_udp(ends, faults, n, period_s, seed=7):
    """Send n timestamped datagrams through a relay delaying them; return (each datagram's
    lateness past its drawn delay as the receiver sees it [ms], in sequence order; the relay's
    to_vehicle stats)."""
    companion, vehicle = ends
    with relay_to(vehicle, faults, directions=(TO_VEHICLE,), seed=seed) as relay:
        threading.Thread(target=send_paced, args=(companion, relay.listen_address, n, period_s),
                         daemon=True).start()
        late_ms = [0.0] * n
        drawn = drawn_delays_ms(faults, seed, n)
        for _ in range(n):
            data = vehicle.recv(100)
            k, t_sent = struct.unpack_from("<Id", data)
            late_ms[k] = 1e3 * (time.monotonic() - t_sent) - drawn[k]
        stats = relay.stop().to_vehicle
    assert stats.delayed == n and stats.forwarded == n and stats.release_late.n == n
    return late_ms, stats


def check_release_timing(late_ms, stats):
    """Released at the due time: never early, the relay's own share of any lateness small.

    What a receiver sees past the drawn delay is the sender's and the relay's threads waking
    late (OS scheduling) plus the relay's own delay. On a quiet machine it is ~0.1-0.2 ms; with
    two or three busy processes on two cores the relay's timed `select` alone wakes ~2 ms late
    at p90 and up to ~9 ms (benchmarks/relay_lateness.py), so no bound on the total or on the
    release lateness both holds under load and catches a relay 1-2 ms late. The relay knows
    how long it asked to wait and when it woke, so it reports the share past that which is its
    own (`release_late_own`: ~1 us p50, <= 32 us p90 under load); that is bounded here. The
    receiver's view must agree: it can only add to the relay's lateness (compared as sorted
    quantiles, the relay's known to 2 %).
    """
    n = len(late_ms)
    assert min(late_ms) >= 0.0, f"released early: {min(late_ms):.3f} ms before the deadline"
    own, rel = stats.release_late_own, stats.release_late
    assert rel.min_us >= 0.0
    assert own.p50_us < 100.0 and own.p90_us < 500.0, \
        f"the relay's own lateness p50 {own.p50_us:.0f} us, p90 {own.p90_us:.0f} us"
    ranked = sorted(late_ms)
    for q, relay_us in ((0.1, None), (0.5, rel.p50_us), (0.9, rel.p90_us)):
        if relay_us is not None:
            seen_us = 1e3 * ranked[min(n - 1, int(q * n))]
            assert seen_us >= relay_us / 1.02 - 1.0, \
                f"p{q * 100:.0f}: the receiver saw {seen_us:.0f} us, less than the relay's {relay_us:.0f} us"


def test_delay_and_jitter_over_udp(ends):
    # the drawn delays' distribution is checked exactly with a fake clock above; here each
    # datagram over real UDP leaves at its own drawn deadline
    faults = FaultSpec(delay_ms=20.0, jitter_ms=5.0)
    late_ms, stats = delayed_over_udp(ends, faults, 200, 0.002)
    drawn = drawn_delays_ms(faults, 7, 200)
    assert 15.0 <= min(drawn) and max(drawn) <= 25.0 and max(drawn) - min(drawn) > 8.0
    check_release_timing(late_ms, stats)


def test_constant_delay_is_released_at_its_due_time(ends):
    late_ms, stats = delayed_over_udp(ends, FaultSpec(delay_ms=10.0), 100, 0.003)
    check_release_timing(late_ms, stats)


def test_release_lateness_counts_the_oversleep_as_the_os_share():
    pipe = pipeline(delay_ms=10.0)
    pipe.push(b"a", 0.0)
    pipe.push(b"b", 0.001)
    # asked to wake at 10 ms, woke at 13 ms, released at 13.01 ms
    assert pipe.pop_due(0.01301, wake=(0.010, 0.013)) == [b"a", b"b"]
    assert pipe.release_late_s.max == pytest.approx(3.01e-3)
    assert pipe.own_late_s.max == pytest.approx(1e-5)                 # both: 13 -> 13.01 ms
    # a wait asked too long is the relay's own lateness
    pipe.push(b"c", 0.1)
    pipe.pop_due(0.112, wake=(0.112, 0.112))
    assert pipe.own_late_s.max == pytest.approx(2e-3)
