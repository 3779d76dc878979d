"""The fault-injecting UDP relay: each fault as configured, counters, errors, and the CLI.

The fault logic is driven first with a fake clock (`FaultPipeline`, exact and fast), then
through real UDP on 127.0.0.1 with OS-assigned ports.
"""
import math
import os
import random
import re
import signal
import socket
import struct
import subprocess
import sys
import threading
import time

import pytest

from quadlink.base.config import ConfigError
from quadlink.mavlink.relay import (FaultPipeline, FaultSpec, Relay, RelayConfig, RelayError,
                            TO_COMPANION, TO_VEHICLE, parse_hostport, parse_outage)

LOOPBACK = "127.0.0.1"


# ---------------------------------------------------------------------------------------------
# helpers

def binomial_bounds(n, p, sigmas=5.0):
    mean, sd = n * p, math.sqrt(n * p * (1 - p))
    return mean - sigmas * sd, mean + sigmas * sd


def pipeline(seed=1, t0=0.0, **faults):
    return FaultPipeline(FaultSpec(**faults), random.Random(seed), t0)


def run_fake_clock(pipe, n, period_s=1e-3, step_s=1e-4, tail_s=1.0):
    """Push datagrams 0..n-1 every `period_s` on a fake clock stepped by `step_s`; return
    [(seq, release_time_s)] in release order."""
    out = []
    t, k = 0.0, 0
    end = n * period_s + tail_s
    while t <= end:
        while k < n and k * period_s <= t + 1e-12:
            for d in pipe.push(struct.pack("<I", k), k * period_s):
                out.append((struct.unpack("<I", d)[0], k * period_s))
            k += 1
        for d in pipe.pop_due(t):
            out.append((struct.unpack("<I", d)[0], t))
        t += step_s
    return out


def udp(timeout_s=2.0):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    s.bind((LOOPBACK, 0))
    s.settimeout(timeout_s)
    return s


def drain(sock, quiet_s=0.3, limit=None):
    """Datagrams until `quiet_s` passes with nothing new (or `limit` reached)."""
    got = []
    sock.settimeout(quiet_s)
    try:
        while limit is None or len(got) < limit:
            got.append(sock.recv(65535))
    except socket.timeout:
        pass
    return got


@pytest.fixture
def ends():
    """(companion socket, vehicle socket)."""
    c, v = udp(), udp()
    yield c, v
    c.close()
    v.close()


def relay_to(vehicle, faults=FaultSpec(), directions=(TO_VEHICLE, TO_COMPANION), seed=7):
    return Relay(RelayConfig.symmetric((LOOPBACK, 0), vehicle.getsockname(), faults,
                                       directions=directions, seed=seed))


def seqs(datagrams):
    return [struct.unpack_from("<I", d)[0] for d in datagrams]


# ---------------------------------------------------------------------------------------------
# configuration errors

@pytest.mark.parametrize("kwargs, word", [
    (dict(loss=1.5), "loss"), (dict(loss=-0.1), "loss"), (dict(duplicate=2), "duplicate"),
    (dict(reorder=-1), "reorder"), (dict(delay_ms=-1), "delay_ms"), (dict(jitter_ms=-0.5), "jitter_ms"),
    (dict(delay_ms=float("nan")), "delay_ms"), (dict(outages_s=((3.0, 2.0),)), "T0 < T1"),
    (dict(outages_s=((1.0, 1.0),)), "T0 < T1"), (dict(outages_s=((-1.0, 2.0),)), ">= 0"),
])
def test_bad_fault_values_are_refused_with_the_field_named(kwargs, word):
    with pytest.raises(ConfigError, match=re.escape(word)):
        FaultSpec(**kwargs)


@pytest.mark.parametrize("text", ["127.0.0.1", ":14540", "127.0.0.1:", "127.0.0.1:abc",
                                  "127.0.0.1:70000", "[::1]:14540", "127.0.0.1:0"])
def test_unparseable_destination_is_refused(text):
    with pytest.raises(ConfigError, match="HOST:PORT|port"):
        parse_hostport(text, "--to")


def test_listen_port_zero_means_os_chosen():
    assert parse_hostport("localhost:0", "--listen", allow_port_zero=True) == ("localhost", 0)


@pytest.mark.parametrize("text", ["5", "5:", "a:b", "1:2:3", "4:3"])
def test_bad_outage_windows_are_refused(text):
    with pytest.raises(ConfigError, match="T0"):
        parse_outage(text)


def test_port_in_use_is_a_clear_error(ends):
    _, vehicle = ends
    taken = udp()
    try:
        cfg = RelayConfig(listen=taken.getsockname(), to=vehicle.getsockname())
        with pytest.raises(RelayError, match="already in use") as e:
            Relay(cfg).start()
        assert e.value.which == "listen"
    finally:
        taken.close()


# ---------------------------------------------------------------------------------------------
# each fault, with a fake clock

def test_no_faults_is_transparent_and_in_order():
    pipe = pipeline()
    out = run_fake_clock(pipe, 500, tail_s=0.0)
    assert [s for s, _ in out] == list(range(500))
    assert all(t == s * 1e-3 for s, t in out)          # released at arrival, no queueing


def test_loss_rate_is_within_binomial_bounds_and_reproducible():
    n, p = 20000, 0.1
    pipes = [pipeline(seed=s, loss=p) for s in (11, 11, 12)]
    kept = [[s for s, _ in run_fake_clock(pipe, n, tail_s=0.0)] for pipe in pipes]
    lo, hi = binomial_bounds(n, p)
    for pipe, k in zip(pipes, kept):
        assert lo <= pipe.dropped_loss <= hi
        assert len(k) == n - pipe.dropped_loss
    assert kept[0] == kept[1]                           # same seed, same datagrams lost
    assert kept[0] != kept[2]


def test_delay_with_jitter_is_uniform_within_bounds():
    d_ms, j_ms, n = 20.0, 5.0, 4000
    out = run_fake_clock(pipeline(delay_ms=d_ms, jitter_ms=j_ms), n, step_s=1e-5)
    assert sorted(s for s, _ in out) == list(range(n))
    lat_ms = [1e3 * (t - s * 1e-3) for s, t in out]
    assert min(lat_ms) >= d_ms - j_ms - 1e-6 and max(lat_ms) <= d_ms + j_ms + 0.011
    assert sum(lat_ms) / n == pytest.approx(d_ms, abs=0.15)
    lat_ms.sort()
    # quartiles of U(15, 25) are 17.5, 20, 22.5
    for q, want in ((0.25, 17.5), (0.5, 20.0), (0.75, 22.5)):
        assert lat_ms[int(q * n)] == pytest.approx(want, abs=0.3)


def test_jitter_larger_than_delay_never_goes_negative():
    pipe = pipeline(delay_ms=1.0, jitter_ms=5.0)
    out = run_fake_clock(pipe, 2000, step_s=1e-5)
    lat = [t - s * 1e-3 for s, t in out]
    assert min(lat) >= 0.0
    immediate = sum(1 for x in lat if x == 0.0)
    assert immediate == pytest.approx(2000 * 0.4, abs=5 * math.sqrt(2000 * 0.24))  # P(u < 0.4)
    assert pipe.delayed == 2000 - immediate


def test_duplicates_are_sent_back_to_back_at_the_configured_rate():
    n, p = 10000, 0.2
    pipe = pipeline(duplicate=p)
    got = [s for s, _ in run_fake_clock(pipe, n, tail_s=0.0)]
    lo, hi = binomial_bounds(n, p)
    assert lo <= pipe.duplicated <= hi
    assert len(got) == n + pipe.duplicated
    assert sorted(set(got)) == list(range(n))
    # every duplicate follows its original immediately
    i = 0
    while i < len(got) - 1:
        if got[i] == got[i + 1]:
            i += 2
        else:
            assert got[i + 1] == got[i] + 1
            i += 1


def test_reorder_swaps_a_datagram_with_the_next_one():
    pipe = pipeline(reorder=1.0)
    got = [s for s, _ in run_fake_clock(pipe, 10, tail_s=0.0)]
    assert got == [1, 0, 3, 2, 5, 4, 7, 6, 9, 8]
    assert pipe.reordered == 5


def test_reorder_rate_and_counter_match_the_inversions():
    n, p = 20000, 0.1
    pipe = pipeline(reorder=p)
    got = [s for s, _ in run_fake_clock(pipe, n, tail_s=0.1)]
    assert sorted(got) == list(range(n))
    inversions = sum(1 for a, b in zip(got, got[1:]) if b == a - 1)
    assert inversions == pipe.reordered
    # a held datagram takes the next one as its partner: swaps per datagram = p / (1 + p)
    assert pipe.reordered / n == pytest.approx(p / (1 + p), rel=0.1)


def test_reorder_without_a_partner_is_released_in_order_after_the_hold():
    pipe = pipeline(reorder=1.0, reorder_hold_ms=30.0)
    assert pipe.push(b"lonely", 0.0) == []
    assert pipe.next_deadline() == pytest.approx(0.030)
    assert pipe.pop_due(0.029) == []
    assert pipe.pop_due(0.030) == [b"lonely"]
    assert pipe.reordered == 0 and pipe.in_flight == 0


def test_outage_windows_drop_everything_that_arrives_inside_them():
    windows = ((0.2, 0.3), (0.5, 0.55))
    pipe = pipeline(outages_s=windows)
    got = {s for s, _ in run_fake_clock(pipe, 1000, tail_s=0.0)}       # 1 kHz for 1 s
    lost = set(range(1000)) - got
    assert lost == set(range(200, 300)) | set(range(500, 550))
    assert pipe.dropped_outage == 150 and pipe.dropped_loss == 0


def test_outage_keeps_the_random_pattern_of_other_datagrams():
    # four draws per datagram whatever happens: an outage does not shift later faults
    a = pipeline(seed=5, loss=0.3)
    b = pipeline(seed=5, loss=0.3, outages_s=((0.1, 0.2),))
    got_a = {s for s, _ in run_fake_clock(a, 500, tail_s=0.0)}
    got_b = {s for s, _ in run_fake_clock(b, 500, tail_s=0.0)}
    assert got_b == {s for s in got_a if not 100 <= s < 200}


def test_datagrams_queued_before_an_outage_still_go_out():
    pipe = pipeline(delay_ms=50.0, outages_s=((0.01, 1.0),))
    assert pipe.push(b"early", 0.0) == []
    assert pipe.push(b"during", 0.02) == []
    assert pipe.pop_due(0.05) == [b"early"]
    assert pipe.dropped_outage == 1


# ---------------------------------------------------------------------------------------------
# over real UDP

def test_ignores_strangers_and_holds_nothing_for_an_unknown_companion(ends):
    companion, vehicle = ends
    stranger = udp()
    with relay_to(vehicle) as relay:
        vehicle.sendto(b"nobody listening yet", relay.vehicle_side_address)
        stranger.sendto(b"spoof", relay.vehicle_side_address)
        time.sleep(0.1)
        companion.sendto(b"hi", relay.listen_address)
        assert vehicle.recv(100) == b"hi"
        assert drain(companion, 0.2) == []
        stats = relay.stop()
    stranger.close()
    assert stats.to_companion.unroutable == 1
    assert stats.to_companion.ignored == 1
    assert stats.to_companion.forwarded == 0


def send_paced(sock, addr, n, period_s, payload=b""):
    t0 = time.monotonic()
    for k in range(n):
        delay = t0 + k * period_s - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        sock.sendto(struct.pack("<Id", k, time.monotonic()) + payload, addr)


def test_loss_over_udp_matches_counters_and_is_reproducible(ends):
    companion, vehicle = ends
    n, p = 3000, 0.2
    kept = []
    for _ in range(2):
        with relay_to(vehicle, FaultSpec(loss=p), seed=123) as relay:
            for k in range(n):
                companion.sendto(struct.pack("<I", k), relay.listen_address)
                if k % 200 == 199:
                    time.sleep(0.002)
            got = seqs(drain(vehicle))
            stats = relay.stop().to_vehicle
        lo, hi = binomial_bounds(n, p)
        assert lo <= stats.dropped_loss <= hi
        assert stats.received == n and len(got) == stats.forwarded == n - stats.dropped_loss
        kept.append(got)
    assert kept[0] == kept[1]


def test_duplicates_over_udp(ends):
    companion, vehicle = ends
    n = 1000
    with relay_to(vehicle, FaultSpec(duplicate=0.25)) as relay:
        for k in range(n):
            companion.sendto(struct.pack("<I", k), relay.listen_address)
        got = seqs(drain(vehicle))
        stats = relay.stop().to_vehicle
    lo, hi = binomial_bounds(n, 0.25)
    assert lo <= stats.duplicated <= hi
    assert len(got) == n + stats.duplicated == stats.forwarded
    assert sorted(set(got)) == list(range(n))


def test_reorder_over_udp(ends):
    companion, vehicle = ends
    with relay_to(vehicle, FaultSpec(reorder=1.0, reorder_hold_ms=200.0)) as relay:
        for k in range(7):
            companion.sendto(struct.pack("<I", k), relay.listen_address)
        got = seqs(drain(vehicle, 0.4))
        stats = relay.stop().to_vehicle
    assert got == [1, 0, 3, 2, 5, 4, 6]                 # the 7th had no partner: sent after the hold
    assert stats.reordered == 3


def test_outage_windows_over_udp(ends):
    companion, vehicle = ends
    n, period = 200, 0.004                              # 0.8 s of traffic
    with relay_to(vehicle, FaultSpec(outages_s=((0.2, 0.4), (0.6, 0.7)))) as relay:
        send_paced(companion, relay.listen_address, n, period)
        got = drain(vehicle)
        stats = relay.stop().to_vehicle
    t_send = [struct.unpack_from("<Id", d)[1] for d in got]
    assert len(got) == n - stats.dropped_outage
    # 75 of 200 datagrams fall in the windows; allow a few at each edge for scheduling
    assert stats.dropped_outage == pytest.approx(75, abs=8)
    # nothing received was sent well inside a window (relative to the first datagram)
    t0 = min(t_send) if t_send else 0.0
    deep = [t - t0 for t in t_send if 0.23 < t - t0 < 0.37 or 0.63 < t - t0 < 0.67]
    assert deep == []


def test_faults_apply_per_direction(ends):
    companion, vehicle = ends
    with relay_to(vehicle, FaultSpec(loss=1.0), directions=(TO_COMPANION,)) as relay:
        companion.sendto(b"up", relay.listen_address)
        data, side = vehicle.recvfrom(100)
        assert data == b"up"
        for _ in range(20):
            vehicle.sendto(b"down", side)
        assert drain(companion, 0.2) == []
        stats = relay.stop()
    assert stats.to_vehicle.forwarded == 1 and stats.to_vehicle.dropped == 0
    assert stats.to_companion.dropped_loss == 20 and stats.to_companion.forwarded == 0


def test_stats_are_a_frozen_record(ends):
    _, vehicle = ends
    with relay_to(vehicle) as relay:
        stats = relay.stop()
    with pytest.raises(Exception):
        stats.to_vehicle.forwarded = 3
    assert "to vehicle" in stats.summary() and "to vehicle" in stats.progress_line()
    assert stats.as_dict()["seed"] == 7


@pytest.mark.parametrize("faults", [FaultSpec(), FaultSpec(delay_ms=2.0, jitter_ms=1.0, loss=0.01)],
                         ids=["clean", "faulty"])
def test_a_10k_datagram_per_second_flood_passes(ends, faults):
    companion, vehicle = ends
    n = 10000  # 10 kHz: 10 datagrams a millisecond for 1 s
    with relay_to(vehicle, faults, seed=3) as relay:
        received = []

        def rx():
            vehicle.settimeout(1.0)
            try:
                while len(received) < n:
                    received.append(vehicle.recv(64))
            except socket.timeout:
                pass
        t = threading.Thread(target=rx)
        t.start()
        t0 = time.monotonic()
        for burst in range(int(n / 10)):                 # 10 datagrams per 1 ms
            delay = t0 + burst * 1e-3 - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            for k in range(10):
                companion.sendto(struct.pack("<I", burst * 10 + k), relay.listen_address)
        t.join()
        stats = relay.stop().to_vehicle
    assert stats.received == n and stats.send_errors == 0
    assert len(received) == stats.forwarded == n - stats.dropped
    # A relay that fell behind would overflow the sockets' buffers (a few hundred datagrams):
    # losses beyond its own, which the counts above catch. Its speed is benchmarks/relay.py's
    # (no timed assertion here: a slow machine is not a bug).
    assert stats.dropped == stats.dropped_loss <= 3 * n * faults.loss + 1


# ---------------------------------------------------------------------------------------------
# the CLI

def _cli(*args, **kw):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "quadlink", "relay", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, **kw)


def test_cli_forwards_and_prints_counters_on_sigint(ends):
    companion, vehicle = ends
    vhost, vport = vehicle.getsockname()
    proc = _cli("--listen", f"{LOOPBACK}:0", "--to", f"{vhost}:{vport}", "--seed", "4",
                "--duplicate", "1", "--stats-interval", "0.2")
    try:
        first = proc.stderr.readline()
        m = re.search(r"companion -> 127\.0\.0\.1:(\d+) ->", first)
        assert m, first
        port = int(m.group(1))
        for k in range(5):
            companion.sendto(struct.pack("<I", k), (LOOPBACK, port))
        got = seqs(drain(vehicle))
        assert got == [0, 0, 1, 1, 2, 2, 3, 3, 4, 4]
        time.sleep(0.3)                                  # at least one progress line
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert "seed 4" in first
    assert re.search(r"to vehicle: fwd 10 drop 0 dup 5", err), err
    assert re.search(r"forwarded\s+10\s+0", out), out
    assert re.search(r"duplicated\s+5\s+0", out), out
    assert "Traceback" not in err


def test_cli_json_and_duration(ends):
    _, vehicle = ends
    proc = _cli("--listen", f"{LOOPBACK}:0", "--to", "%s:%d" % vehicle.getsockname(),
                "--duration", "0.3", "--stats-interval", "0", "--json", "--seed", "9")
    out, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    import json
    doc = json.loads(out)
    assert doc["seed"] == 9 and doc["to_vehicle"]["forwarded"] == 0


def run_cli(capsys, *args):
    """`quadlink relay ARGS` in-process: (exit status, stderr)."""
    from quadlink.cli.main import main
    try:
        status = main(["relay", *args])
    except SystemExit as e:             # argparse usage errors
        status = e.code
    return status, capsys.readouterr().err


@pytest.mark.parametrize("args, flag", [
    (["--loss", "1.5"], "--loss"), (["--duplicate", "-0.1"], "--duplicate"),
    (["--reorder", "x"], "--reorder"), (["--delay", "-5"], "--delay"),
    (["--jitter", "-1"], "--jitter"), (["--outage", "3:2"], "--outage"),
    (["--outage", "1:2", "7"], "--outage"), (["--seed", "1.5"], "--seed"),
])
def test_cli_bad_fault_arguments_exit_2_naming_the_flag(capsys, args, flag):
    status, err = run_cli(capsys, "--listen", f"{LOOPBACK}:0", "--to", f"{LOOPBACK}:9", *args)
    assert status == 2
    assert f"argument {flag}:" in err, err


@pytest.mark.parametrize("listen, to, flag", [
    ("127.0.0.1", "127.0.0.1:9", "--listen"), ("127.0.0.1:0", "localhost", "--to"),
    ("127.0.0.1:0", "127.0.0.1:0", "--to"), ("127.0.0.1:0", "127.0.0.1:99999", "--to"),
])
def test_cli_bad_addresses_exit_2_naming_the_flag(capsys, listen, to, flag):
    status, err = run_cli(capsys, "--listen", listen, "--to", to)
    assert status == 2
    assert f"argument {flag}:" in err and ("HOST:PORT" in err or "port" in err), err


def test_cli_port_in_use_exits_2(capsys):
    taken = udp()
    try:
        status, err = run_cli(capsys, "--listen", "%s:%d" % taken.getsockname(), "--to", f"{LOOPBACK}:9")
    finally:
        taken.close()
    assert status == 2
    assert "--listen" in err and "already in use" in err, err
