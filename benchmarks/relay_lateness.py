"""What a delayed datagram's lateness through the relay is made of, quiet and under CPU load.

    python -m benchmarks.relay_lateness [--busy 0 2 3] [--repeats 3]

The scenario of tests/test_relay_timing.py's constant-delay test (100 datagrams every 3 ms, 10 ms
delay, sender thread + relay thread + receiving main thread in one process), instrumented:

- ingress: sender's timestamp -> the relay's `now` when it queued the datagram;
- relay wake: the relay's release `now` - the deadline (what `release_late_s` records);
- send: release `now` -> `sendto` returned, in the relay thread;
- rx wake: `sendto` returned -> the receiving thread's `recv` returned;
- total: what the test sees (arrival - send - delay).

Then the relay's own record (`release_late`, and `release_late_own`: less the OS's oversleep
of the relay's timed wait). Plus a baseline of the same mechanism with no relay: a thread in `select.select` with a
timeout, its wake-up lateness, interleaved with the relay runs.
Load: `python -c "while True: pass"` processes, started before and killed after each run.
"""
from __future__ import annotations

import argparse
import select
import socket
import statistics
import struct
import subprocess
import sys
import threading
import time

from quadlink.mavlink import relay as relay_mod
from quadlink.mavlink.faults import FaultPipeline, FaultSpec

N, PERIOD_S, DELAY_MS = 100, 0.003, 10.0


class _Log:
    def __init__(self):
        self.queued = {}        # seq -> relay now at push
        self.released = {}      # seq -> (deadline, release now)
        self.sent = []          # sendto returned, in order (one direction, constant delay: FIFO)


LOG = _Log()


class _TracedPipeline(FaultPipeline):
    def push(self, data, now):
        LOG.queued[struct.unpack_from("<I", data)[0]] = now
        return super().push(data, now)

    def pop_due(self, now, wake=None):
        due = sorted(e for e in self._heap if e[0] <= now)
        for deadline, _, data in due:
            LOG.released[struct.unpack_from("<I", data)[0]] = (deadline, now)
        return super().pop_due(now, wake)


class _TracedSocket(socket.socket):
    def sendto(self, *args):
        n = super().sendto(*args)
        LOG.sent.append(time.monotonic())
        return n


def _bind(addr, which):
    s = _TracedSocket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(addr)
    return s


def _send_paced(sock, addr):
    t0 = time.monotonic()
    for k in range(N):
        delay = t0 + k * PERIOD_S - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        sock.sendto(struct.pack("<Id", k, time.monotonic()), addr)


def relay_run() -> dict:
    global LOG
    LOG = _Log()
    c, v = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    for s in (c, v):
        s.bind(("127.0.0.1", 0))
    v.settimeout(2.0)
    cfg = relay_mod.RelayConfig.symmetric(("127.0.0.1", 0), v.getsockname(), FaultSpec(delay_ms=DELAY_MS),
                                          directions=(relay_mod.TO_VEHICLE,), seed=7)
    rx = []
    with relay_mod.Relay(cfg) as r:
        threading.Thread(target=_send_paced, args=(c, r.listen_address), daemon=True).start()
        for _ in range(N):
            data = v.recv(100)
            rx.append((time.monotonic(), *struct.unpack_from("<Id", data)))
        stats = r.stop().to_vehicle
    c.close()
    v.close()
    parts = {k: [] for k in ("ingress", "relay wake", "send", "rx wake", "total")}
    for i, (t_rx, seq, t_tx) in enumerate(rx):
        deadline, t_rel = LOG.released[seq]
        t_sent = LOG.sent[i]
        parts["ingress"].append(LOG.queued[seq] - t_tx)
        parts["relay wake"].append(t_rel - deadline)
        parts["send"].append(t_sent - t_rel)
        parts["rx wake"].append(t_rx - t_sent)
        parts["total"].append(t_rx - t_tx - DELAY_MS / 1e3)
    return parts, stats


def baseline_run(n=N) -> dict:
    """A thread waking from select at deadlines 3 ms apart, the main thread blocked in recv."""
    late = []
    a, b = socket.socketpair()

    def waker():
        t0 = time.monotonic() + 0.01
        for k in range(n):
            due = t0 + k * PERIOD_S
            select.select([a], (), (), max(0.0, due - time.monotonic()))
            late.append(time.monotonic() - due)
        b.send(b"x")
    t = threading.Thread(target=waker, daemon=True)
    t.start()
    a.settimeout(5.0)
    a.recv(1)
    t.join(5.0)
    a.close()
    b.close()
    return {"select wake (baseline)": late}


def _q(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))]


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--busy", type=int, nargs="+", default=[0, 2, 3])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    relay_mod.FaultPipeline = _TracedPipeline
    relay_mod.Relay._bind = staticmethod(_bind)
    for busy in args.busy:
        for rep in range(args.repeats):
            procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(busy)]
            try:
                time.sleep(0.2 if busy else 0.0)
                res, stats = relay_run()
                res.update(baseline_run())
            finally:
                for p in procs:
                    p.kill()
                for p in procs:
                    p.wait(5.0)
            print(f"busy {busy} run {rep}: (us) p50 / p90 / max")
            for k, xs in res.items():
                if xs:
                    print(f"  {k:24}{1e6 * statistics.median(xs):9.0f} {1e6 * _q(xs, 0.9):9.0f} "
                          f"{1e6 * max(xs):9.0f}")
            for label, lat in (("relay stat: release", stats.release_late),
                               ("relay stat: its own", stats.release_late_own)):
                print(f"  {label:24}{lat.p50_us:9.0f} {lat.p90_us:9.0f} {lat.max_us:9.0f}")


if __name__ == "__main__":
    main()
