"""The fault-injecting relay: throughput, CPU per datagram, added latency, delay accuracy.

    python -m benchmarks.relay [--quick]

The relay runs as `python -m quadlink relay` in its own process; the sender and the
receiver are two more processes (each with its own GIL, like a companion and a vehicle).
Latency uses CLOCK_MONOTONIC, shared by every process on the machine. The sender paces
itself in bursts once a millisecond and sleeps between them, so it does not spin a core.
`relay_rows` has the `SECTIONS` signature of benchmarks/__main__.py.
"""
from __future__ import annotations

import os
import re
import signal
import socket
import statistics
import struct
import subprocess
import sys
import time
from multiprocessing import get_context

from .core import Row, table

_HEAD = struct.Struct("<Qq")        # sequence number, send time [ns, CLOCK_MONOTONIC]


def _receiver(port_q, result_q, n_expected, idle_timeout_s):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    s.bind(("127.0.0.1", 0))
    port_q.put(s.getsockname()[1])
    s.settimeout(idle_timeout_s)
    lat_ns, first, last = [], None, None
    try:
        while len(lat_ns) < n_expected:
            data = s.recv(2048)
            now = time.monotonic_ns()
            lat_ns.append(now - _HEAD.unpack_from(data)[1])
            first = first or now
            last = now
    except socket.timeout:
        pass
    result_q.put((lat_ns, first, last))


def _sender(port, n, rate_hz, size):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    pad = b"\x00" * max(0, size - _HEAD.size)
    per_ms = max(1, round(rate_hz / 1000))
    t0 = time.monotonic()
    i = k = 0
    while i < n:
        delay = t0 + k * 1e-3 - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        for _ in range(min(per_ms, n - i)):
            s.sendto(_HEAD.pack(i, time.monotonic_ns()) + pad, ("127.0.0.1", port))
            i += 1
        k += 1


def _cpu_s(pid):
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run_case(n, rate_hz, relay_args=None, size=64):
    """One run: returns dict(delivered, latency_us sorted, rx_rate, relay_cpu_us)."""
    ctx = get_context("spawn")
    port_q, res_q = ctx.Queue(), ctx.Queue()
    rx = ctx.Process(target=_receiver, args=(port_q, res_q, n, 2.0))
    rx.start()
    target = rx_port = port_q.get()
    relay = cpu0 = None
    if relay_args is not None:
        relay = subprocess.Popen(
            [sys.executable, "-m", "quadlink", "relay", "--listen", "127.0.0.1:0",
             "--to", f"127.0.0.1:{rx_port}", "--stats-interval", "0", *relay_args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = relay.stderr.readline()
        target = int(re.search(r"-> 127\.0\.0\.1:(\d+) ->", line).group(1))
        time.sleep(0.3)                 # let it settle into select()
        cpu0 = _cpu_s(relay.pid)
    tx = ctx.Process(target=_sender, args=(target, n, rate_hz, size))
    tx.start()
    tx.join()
    lat_ns, first, last = res_q.get()
    rx.join()
    cpu_us = None
    if relay is not None:
        cpu_us = 1e6 * (_cpu_s(relay.pid) - cpu0) / n
        # SIGTERM stops it as Ctrl-C does (summary, exit 0), and is never ignored: a benchmark
        # started in the background (`cmd &`) hands its children SIGINT ignored.
        relay.send_signal(signal.SIGTERM)
        try:
            relay.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            # a shutdown this slow is worth seeing, but it is not the figure measured here
            relay.kill()
            relay.communicate()
            print("[bench] relay took > 30 s to stop after SIGTERM; killed", file=sys.stderr)
    lat_us = sorted(x / 1000.0 for x in lat_ns)
    rate = (len(lat_ns) - 1) / ((last - first) / 1e9) if len(lat_ns) > 1 else 0.0
    return {"delivered": len(lat_ns) / n, "latency_us": lat_us, "rx_rate": rate, "relay_cpu_us": cpu_us}


def _q(xs, p):
    return xs[min(len(xs) - 1, int(p * len(xs)))] if xs else float("nan")


def _med(runs, f):
    vals = [f(r) for r in runs]
    return statistics.median(vals), (max(vals) - min(vals)) / 2


def relay_rows(quick: bool) -> list[Row]:
    reps = 1 if quick else 3
    n_slow, n_fast = (1000, 20000) if quick else (5000, 50000)
    cases = {
        "direct 1k": (n_slow, 1000, None), "relay 1k": (n_slow, 1000, []),
        "delay 1k": (n_slow, 1000, ["--delay", "5"]),
        "relay 10k": (n_fast, 10000, []),
        "faults 10k": (n_fast, 10000, ["--delay", "5", "--jitter", "2", "--loss", "0.01", "--seed", "1"]),
        "relay 40k": (n_fast, 40000, []),
    }
    runs = {k: [run_case(*v) for _ in range(reps)] for k, v in cases.items()}
    p50 = lambda r: _q(r["latency_us"], 0.5)        # noqa: E731
    direct, _ = _med(runs["direct 1k"], p50)
    relay, relay_s = _med(runs["relay 1k"], p50)
    late, late_s = _med(runs["delay 1k"], lambda r: p50(r) - 5000.0)
    late99, late99_s = _med(runs["delay 1k"], lambda r: _q(r["latency_us"], 0.99) - 5000.0)
    rows = [
        Row("relay: one-way latency p50, no faults, 1 kHz", "us", relay, relay_s,
            "direct UDP, same path", direct, "<= 200 us", relay <= 200.0),
        Row("relay: 5 ms delay released late by, p50, 1 kHz", "us", late, late_s, "", None, "< 1000 us",
            late < 1000.0),
        Row("relay: 5 ms delay released late by, p99, 1 kHz", "us", late99, late99_s, "", None, ""),
    ]
    for key, label in (("relay 10k", "no faults"), ("faults 10k", "delay 5+-2 ms, loss 1 %"),
                       ("relay 40k", "no faults")):
        rate = cases[key][1]
        want = 0.99 if "loss" in label else 1.0
        d, d_s = _med(runs[key], lambda r: 100.0 * r["delivered"])
        cpu, cpu_s = _med(runs[key], lambda r: r["relay_cpu_us"])
        rows.append(Row(f"relay: delivered at {rate // 1000} kHz, {label}", "%", d, d_s, "", None,
                        f">= {100 * want - 0.3:g} %", d >= 100 * want - 0.3))
        rows.append(Row(f"relay: CPU per datagram at {rate // 1000} kHz, {label}", "us", cpu, cpu_s,
                        "", None, ""))
    return rows


SECTIONS = (relay_rows,)


if __name__ == "__main__":
    os.environ.setdefault("MAVLINK20", "1")
    print(table(relay_rows("--quick" in sys.argv)))
