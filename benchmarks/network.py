"""Network figures: the companion and the bundled vehicle over MAVLink/UDP on loopback.

    python -m benchmarks --only lockstep_rows realtime_rows latency_rows telemetry_rows memory_rows

The vehicle always runs as its own process (`python -m quadlink.cli.sim`, as a user runs it),
so the companion's CPU and memory are its own. The companion side runs in this process
(`quadlink.companion.offboard.fly`) or, for the memory figure, as `python -m quadlink fly`. Times across
processes use CLOCK_MONOTONIC, which every process on the machine shares. Each section has the
`SECTIONS` signature of benchmarks/__main__.py; none fails on a slow machine.

Pinning: lockstep peers never run at the same time, so both on one core saves the cross-core
wake-up (docs/performance.md); the lockstep figure is measured both ways.
"""
from __future__ import annotations

import os
import re
import resource
import socket
import statistics
import subprocess
import sys
import time
from contextlib import contextmanager
from multiprocessing import get_context
from pathlib import Path

from .core import Row

os.environ.setdefault("MAVLINK20", "1")

REPO = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "PYTHONUNBUFFERED": "1", "MAVLINK20": "1"}


# --------------------------------------------------------------------------- helpers


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _pin_cpu() -> int | None:
    """The core both lockstep peers share: the last one this process may use."""
    try:
        cpus = sorted(os.sched_getaffinity(0))
    except AttributeError:
        return None
    return cpus[-1] if cpus else None


@contextmanager
def _affinity(cpu):
    """Pin this process to `cpu` (None: leave it) for the duration."""
    if cpu is None or not hasattr(os, "sched_setaffinity"):
        yield
        return
    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {cpu})
    try:
        yield
    finally:
        os.sched_setaffinity(0, before)


@contextmanager
def vehicle(*, lockstep: bool, speed: float = 1.0, scenario: str | None = "nominal", cpu=None):
    """`python -m quadlink.cli.sim` on free loopback ports; yields (Popen, api_port)."""
    dead = _free_udp_port()
    cmd = [sys.executable, "-m", "quadlink.cli.sim", "--api-port", "0", "--gcs-port", "0",
           "--api-remote-port", str(dead), "--gcs-remote-port", str(dead), "--quiet"]
    cmd += ["--lockstep"] if lockstep else ["--speed", f"{speed:g}"]
    if scenario:
        cmd += ["--scenario", scenario]
    pre = (lambda: os.sched_setaffinity(0, {cpu})) if cpu is not None else None
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV,
                            cwd=REPO, preexec_fn=pre)
    try:
        line = proc.stdout.readline()
        m = re.search(r"ready api=(\d+)", line)
        if not m:
            raise RuntimeError(f"the vehicle did not start: {line!r} {proc.stderr.read()[-2000:]}")
        yield proc, int(m.group(1))
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        proc.stdout.close()
        proc.stderr.close()


def _fly_config(port: int, *, rate_hz: float, duration_s: float, lockstep: bool, controller="absmc-ext",
                scenario="nominal", **kw):
    import controllers
    from quadlink.companion.flyconfig import LawConfig, LinkConfig, LogConfig
    from quadlink.companion.missionconfig import MissionConfig
    from quadlink.companion.offboard import FlyConfig
    from quadlink.offline.scenarios import load_scenario
    scn = load_scenario(scenario)
    base = dict(trajectory=scn.trajectory, trajectory_name=scn.name, model=scn.model, scenario=scn,
                link=LinkConfig(url=f"udpout:127.0.0.1:{port}", connect_timeout_s=10.0),
                law=LawConfig(controller=controller),
                mission=MissionConfig(setpoint="rates", rate_hz=rate_hz, duration_s=duration_s, takeoff_alt_m=1.5,
                                      hold_s=0.5, want_lockstep=lockstep),
                steady_from_s=min(scn.timing.steady_from_s, duration_s / 2), log=LogConfig(dir=None),
                handle_signals=False, controller_obj=controllers.make_controller(controller, scn.model))
    base.update(kw)
    return FlyConfig(**base)


def _cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def _proc_cpu_s(pid: int) -> float:
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _rss_mb(pid: int) -> float:
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def _q(xs, p):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(p * len(xs)))] if xs else float("nan")


def _half_range(xs) -> float:
    return (max(xs) - min(xs)) / 2 if xs else 0.0


# --------------------------------------------------------------------------- echo ceiling


def _echo_server(port_q, n, cpu):
    """A bare pymavlink peer: for each SET_ATTITUDE_TARGET, one ATTITUDE and one
    LOCAL_POSITION_NED back (what a lockstep vehicle sends at least), nothing else."""
    os.environ["MAVLINK20"] = "1"
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    from pymavlink.dialects.v20 import common as mavlink2
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(10.0)
    port_q.put(s.getsockname()[1])
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    k = 0
    try:
        while k < n:
            data, addr = s.recvfrom(2048)
            for m in mav.parse_buffer(data) or []:
                if m.get_type() == "SET_ATTITUDE_TARGET":
                    k += 1
                    t = m.time_boot_ms
                    s.sendto(mav.attitude_encode(t, 0.01, 0.02, 0.03, 0.1, 0.2, 0.3).pack(mav), addr)
                    s.sendto(mav.local_position_ned_encode(t, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3).pack(mav), addr)
    except socket.timeout:
        pass


def echo_ceiling(n: int, cpu=None) -> dict:
    """Round trips (setpoint out, ATTITUDE and LOCAL_POSITION_NED back) through raw sockets and
    pymavlink's codec on both sides; returns rtt samples [us]."""
    from pymavlink.dialects.v20 import common as mavlink2
    ctx = get_context("spawn")
    q = ctx.Queue()
    srv = ctx.Process(target=_echo_server, args=(q, n, cpu))
    srv.start()
    port = q.get(timeout=30)
    mav = mavlink2.MAVLink(None, srcSystem=245, srcComponent=191)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.connect(("127.0.0.1", port))
    s.settimeout(5.0)
    rtt = []
    with _affinity(cpu):
        for k in range(n):
            t0 = time.perf_counter()
            s.send(mav.set_attitude_target_encode(k, 1, 1, 128, [1.0, 0.0, 0.0, 0.0],
                                                  0.01, -0.02, 0.03, 0.5).pack(mav))
            got = 0
            while got < 2:
                for m in mav.parse_buffer(s.recv(2048)) or []:
                    if m.get_type() in ("ATTITUDE", "LOCAL_POSITION_NED"):
                        got += 1
            rtt.append((time.perf_counter() - t0) * 1e6)
    srv.join(15)
    s.close()
    return {"rtt_us": rtt}


# --------------------------------------------------------------------------- sections


def lockstep_rows(quick: bool) -> list[Row]:
    """Lockstep flight over UDP, 100 Hz control / 1 kHz physics, absmc-ext rate setpoints on the
    helix, vehicle in its own process; against the echo ceiling (one round trip per 10 ms of
    simulated time), both unpinned and with both processes pinned to one core."""
    from quadlink.companion.offboard import fly
    reps = 1 if quick else 3
    dur = 5.0 if quick else 20.0
    n_echo = 1000 if quick else 5000
    rows = []
    for label, cpu in (("both pinned to one core", _pin_cpu()), ("unpinned", None)):
        rtfs, extra = [], {}
        for _ in range(reps):
            with vehicle(lockstep=True, cpu=cpu) as (_, port), _affinity(cpu):
                res = fly(_fly_config(port, rate_hz=100.0, duration_s=dur, lockstep=True))
            if not res.lockstep or res.loop.get("realtime_factor") is None:
                raise RuntimeError(f"lockstep flight did not run in lockstep: {res.outcome} {res.reason}")
            rtfs.append(res.loop["realtime_factor"])
            extra = {"outcome": str(res.outcome), "lockstep_resends": res.loop.get("lockstep_resends")}
        ceil_runs = [echo_ceiling(n_echo, cpu) for _ in range(reps)]
        ceilings = [0.01e6 / statistics.mean(r["rtt_us"]) for r in ceil_runs]
        rtf, ceiling = statistics.median(rtfs), statistics.median(ceilings)
        rtt_p50 = statistics.median(_q(r["rtt_us"], 0.5) for r in ceil_runs)
        rows.append(Row(f"lockstep flight 100 Hz ctrl / 1 kHz phys, {label}", "x RT", rtf, _half_range(rtfs),
                        "bare pymavlink echo loop (ceiling)", ceiling, ">= 40 x, >= 0.8 of ceiling",
                        rtf >= 40.0 and rtf >= 0.8 * ceiling,
                        {**extra, "flight_s": dur, "echo_rtt_p50_us": rtt_p50, "repeats": reps,
                         "cpu": cpu}))
    return rows


def _vehicle_step_costs(n_steps: int) -> dict:
    """The bundled vehicle's own CPU per lockstep step (10 ms: 10 physics steps, 2.5 inner-loop
    ticks), in this process and without sockets: decode-free `handle` of a rate setpoint,
    `advance`, and the step's telemetry (encode included). Flown in offboard at hover."""
    from pymavlink.dialects.v20 import common as mavlink2
    from sim_bridge.server import LOCKSTEP_FORCED, SimVehicle
    from sim_bridge.vehicle_config import load_sim_config

    tx = mavlink2.MAVLink(None, srcSystem=245, srcComponent=191)
    rx = mavlink2.MAVLink(None)

    def wire(msg):
        return rx.parse_buffer(msg.pack(tx))[0]

    def rates(thrust):
        return wire(mavlink2.MAVLink_set_attitude_target_message(
            0, 1, 1, mavlink2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE, [1, 0, 0, 0], 0.0, 0.0, 0.0, thrust))

    veh = SimVehicle(load_sim_config())
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    veh.handle(rates(0.5), "api")
    veh.handle(wire(mavlink2.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)), "api")
    veh.handle(wire(mavlink2.MAVLink_command_long_message(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)), "api")
    climb, hover = rates(0.75), rates(0.5)
    for k in range(150):  # climb away from the ground, then hover
        veh.handle(climb if k < 60 else hover, "api")
        veh.advance(10)
        veh.telemetry("api", LOCKSTEP_FORCED)
        veh.drain()
    if veh.physics.landed:
        raise RuntimeError("the vehicle did not take off for the step-cost measurement")
    pc = time.perf_counter
    t_handle = t_adv = t_tel = 0.0
    for _ in range(n_steps):
        t0 = pc()
        veh.handle(hover, "api")
        t1 = pc()
        veh.advance(10)
        t2 = pc()
        veh.telemetry("api", LOCKSTEP_FORCED)
        for _, m in veh.drain():
            m.pack(mav)
        t3 = pc()
        t_handle += t1 - t0
        t_adv += t2 - t1
        t_tel += t3 - t2
    t4 = pc()
    for _ in range(n_steps * 10):
        veh.physics.step()
    t_phys = pc() - t4
    k = 1e6 / n_steps
    return {"handle_us": k * t_handle, "advance_us": k * t_adv, "telemetry_us": k * t_tel,
            "physics_us": k * t_phys}


def lockstep_budget_rows(quick: bool) -> list[Row]:
    """Where a lockstep step's time goes: the vehicle's own CPU per 10 ms step (in process),
    the echo round trip and the whole step (pinned), and what is left for the companion.
    The 40 x goal is 250 us a step; a row shows each share of it."""
    from quadlink.companion.offboard import fly
    n = 300 if quick else 2000
    cpu = _pin_cpu()
    with _affinity(cpu):
        runs = [_vehicle_step_costs(n) for _ in range(1 if quick else 3)]
    med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    vehicle_us = med["handle_us"] + med["advance_us"] + med["telemetry_us"]
    with vehicle(lockstep=True, cpu=cpu) as (_, port), _affinity(cpu):
        res = fly(_fly_config(port, rate_hz=100.0, duration_s=5.0 if quick else 20.0, lockstep=True))
    step_us = 1e4 / res.loop["realtime_factor"]
    echo = echo_ceiling(1000 if quick else 5000, cpu)
    echo_us = statistics.mean(echo["rtt_us"])
    rest_us = step_us - echo_us - vehicle_us
    budget = "a 40 x step: 250 us"
    return [
        Row("lockstep step: vehicle handle + advance + telemetry (in process)", "us", vehicle_us, 0.0,
            budget, 250.0, "", None, {k: round(v, 1) for k, v in med.items()}),
        Row("lockstep step: of which 10 physics steps", "us", med["physics_us"], 0.0,
            budget, 250.0, "", None),
        Row("lockstep step: pymavlink echo round trip (pinned)", "us", echo_us, 0.0, budget, 250.0, "", None),
        Row("lockstep step: whole step of a flight (pinned)", "us", step_us, 0.0, budget, 250.0, "", None),
        Row("lockstep step: rest (companion + extra telemetry codec)", "us", rest_us, 0.0, budget, 250.0, "",
            None),
    ]


def realtime_rows(quick: bool) -> list[Row]:
    """The companion's real-time loop (absmc-ext, rate setpoints) at 100, 250 and 500 Hz against
    a real-time vehicle: lateness of each tick against its absolute deadline, missed
    deadlines, and the companion process's CPU over the flight (takeoff included)."""
    from quadlink.companion.offboard import fly
    dur = 6.0 if quick else 60.0  # --quick: the whole run stays under 2 minutes
    rows = []
    for rate in (100.0, 250.0, 500.0):
        with vehicle(lockstep=False) as (_, port):
            cpu0, w0 = _cpu_s(), time.monotonic()
            res = fly(_fly_config(port, rate_hz=rate, duration_s=dur, lockstep=False))
            cpu_pct = 100.0 * (_cpu_s() - cpu0) / (time.monotonic() - w0)
        lp = res.loop
        p50, p99, mx = (1e3 * (lp.get(k) or float("nan")) for k in
                        ("lateness_p50_ms", "lateness_p99_ms", "lateness_max_ms"))
        misses = lp.get("deadline_misses") or 0
        tag = f"real-time loop {rate:.0f} Hz, {dur:.0f} s"
        goal = rate == 250.0
        rows += [
            Row(f"{tag}: lateness p50", "us", p50, 0.0, "", None, ""),
            Row(f"{tag}: lateness p99", "us", p99, 0.0, "", None, "<= 500 us" if goal else "",
                (p99 <= 500.0) if goal else None),
            Row(f"{tag}: lateness max", "us", mx, 0.0, "", None, ""),
            Row(f"{tag}: missed deadlines", "ticks", float(misses), 0.0, "ticks in the flight",
                float(lp.get("ticks") or 0), "0" if goal else "", (misses == 0) if goal else None,
                {"outcome": str(res.outcome), "achieved_hz": lp.get("achieved_hz"),
                 "stale_ticks": lp.get("stale_ticks")}),
            Row(f"{tag}: companion CPU", "%", cpu_pct, 0.0, "", None, "<= 10 %" if goal else "",
                (cpu_pct <= 10.0) if goal else None),
        ]
    return rows


def _latency_vehicle(port_q, res_q, run_s):
    """The bundled vehicle (real time), with each setpoint's hand-over to the autopilot
    stamped: a SET_ATTITUDE_TARGET's time_boot_ms carries the sender's sequence number."""
    os.environ["MAVLINK20"] = "1"
    from quadlink.cli.sim import make_server
    dead = _free_udp_port()
    server = make_server(None, "nominal", lockstep=False, api_bind_port=0, gcs_bind_port=0,
                         api_remote_port=dead, gcs_remote_port=dead)
    veh = server.vehicle
    stamps = {}
    orig = veh.handle

    def handle(msg, link):
        if msg.get_type() == "SET_ATTITUDE_TARGET":
            stamps[msg.time_boot_ms] = time.monotonic_ns()
        orig(msg, link)

    veh.handle = handle
    port_q.put(server.ports["api"])
    server.run(duration_s=run_s)
    server.close()
    res_q.put(stamps)


def _udp_echo(port_q, n):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(5.0)
    port_q.put(s.getsockname()[1])
    try:
        for _ in range(n):
            data, addr = s.recvfrom(2048)
            s.sendto(data, addr)
    except socket.timeout:
        pass


def latency_rows(quick: bool) -> list[Row]:
    """Setpoint latency: the companion's Link.send of a SET_ATTITUDE_TARGET until the vehicle
    hands it to its autopilot (both stamped with CLOCK_MONOTONIC), at 250 Hz, real time;
    against a raw UDP round trip between two processes."""
    from pymavlink.dialects.v20 import common as mavlink2
    from quadlink.mavlink.link import Link, open_transport, parse_url
    n = 500 if quick else 5000
    ctx = get_context("spawn")
    # reference: bare UDP round trip
    q = ctx.Queue()
    echo = ctx.Process(target=_udp_echo, args=(q, n))
    echo.start()
    port = q.get(timeout=30)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.connect(("127.0.0.1", port))
    s.settimeout(5.0)
    rtt = []
    for _ in range(n):
        t0 = time.perf_counter()
        s.send(b"x" * 60)
        s.recv(2048)
        rtt.append((time.perf_counter() - t0) * 1e6)
        time.sleep(0.004)
    echo.join(10)
    s.close()
    # the vehicle
    period = 1 / 250.0
    run_s = n * period + 8.0
    pq, rq = ctx.Queue(), ctx.Queue()
    veh = ctx.Process(target=_latency_vehicle, args=(pq, rq, run_s))
    veh.start()
    port = pq.get(timeout=60)
    link = Link(open_transport(parse_url(f"udpout:127.0.0.1:{port}")))
    sent = {}
    time.sleep(0.5)
    t_next = time.monotonic()
    for k in range(1, n + 1):
        t_next += period
        while time.monotonic() < t_next:
            link.receive()  # keep our socket drained, as the companion does
            time.sleep(0.0005)
        msg = mavlink2.MAVLink_set_attitude_target_message(k, 1, 1, 128, [1.0, 0.0, 0.0, 0.0],
                                                           0.0, 0.0, 0.0, 0.0)
        sent[k] = time.monotonic_ns()
        link.send(msg)
    stamps = rq.get(timeout=run_s + 30)
    veh.join(10)
    link.close()
    lat = [(stamps[k] - t) / 1e3 for k, t in sent.items() if k in stamps]
    got = len(lat) / n
    p50, p99 = _q(lat, 0.5), _q(lat, 0.99)
    rtt50 = _q(rtt, 0.5)
    return [
        Row("setpoint latency send -> vehicle applies, p50", "us", p50, 0.0,
            "raw UDP round trip p50", rtt50, "<= 150 us", p50 <= 150.0, {"delivered": got, "n": n}),
        Row("setpoint latency send -> vehicle applies, p99", "us", p99, 0.0,
            "raw UDP round trip p99", _q(rtt, 0.99), ""),
    ]


def _telemetry_probe(port: int, window_s: float, rates: dict) -> dict:
    """Ask for `rates` {message: Hz} on the API link, then count what arrives in `window_s` of
    wall time, and how far the vehicle's clock (time_boot_ms) moved."""
    from pymavlink.dialects.v20 import common as mavlink2
    from quadlink.mavlink.link import Link, companion_heartbeat, open_transport, parse_url
    link = Link(open_transport(parse_url(f"udpout:127.0.0.1:{port}")))
    link.send(companion_heartbeat())
    ids = {"ATTITUDE": mavlink2.MAVLINK_MSG_ID_ATTITUDE,
           "LOCAL_POSITION_NED": mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED}
    for name, hz in rates.items():
        link.send(mavlink2.MAVLink_command_long_message(1, 1, 511, 0, ids[name], 1e6 / hz, 0, 0, 0, 0, 0))
    settle = time.monotonic() + 1.0
    while time.monotonic() < settle:
        link.wait(0.05)
        link.receive()
    counts = {n: 0 for n in rates}
    boot = {n: [] for n in rates}
    t0 = time.monotonic()
    t_end = t0 + window_s
    next_hb = t0
    while True:
        now = time.monotonic()
        if now >= t_end:
            break
        if now >= next_hb:
            link.send(companion_heartbeat())
            next_hb += 1.0
        link.wait(min(0.05, t_end - now))
        for m in link.receive():
            name = m.get_type()
            if name in counts:
                counts[name] += 1
                boot[name].append(m.time_boot_ms)
    wall = time.monotonic() - t0
    link.close()
    return {"counts": counts, "boot_ms": boot, "wall_s": wall}


def telemetry_rows(quick: bool) -> list[Row]:
    """Telemetry rates the vehicle achieves against those requested (SET_MESSAGE_INTERVAL), in
    its simulated time, and its pacing (simulated seconds per wall second against --speed),
    at 1x and 10x."""
    window = 5.0 if quick else 20.0
    rates = {"ATTITUDE": 50.0, "LOCAL_POSITION_NED": 30.0}
    rows = []
    for speed in (1.0, 10.0):
        with vehicle(lockstep=False, speed=speed) as (_, port):
            r = _telemetry_probe(port, window, rates)
        for name, hz in rates.items():
            b = r["boot_ms"][name]
            if len(b) < 2:
                raise RuntimeError(f"telemetry probe: too few {name} at {speed:g}x: {r['counts']}")
            sim_s = (b[-1] - b[0]) / 1e3
            achieved = (len(b) - 1) / sim_s if sim_s > 0 else float("nan")
            err = 100.0 * (achieved - hz) / hz
            rows.append(Row(f"telemetry {name} at {speed:g}x: achieved rate (sim time)", "Hz", achieved, 0.0,
                            "requested", hz, "within 2 %", abs(err) <= 2.0,
                            {"error_pct": err, "received": len(b), "wall_hz": len(b) / r["wall_s"]}))
        b = r["boot_ms"]["ATTITUDE"]
        pace = (b[-1] - b[0]) / 1e3 / r["wall_s"]
        err = 100.0 * (pace - speed) / speed
        rows.append(Row(f"vehicle pacing at {speed:g}x: sim s per wall s", "x", pace, 0.0, "--speed", speed,
                        "within 2 %", abs(err) <= 2.0, {"error_pct": err}))
    return rows


def memory_rows(quick: bool) -> list[Row]:
    """Resident memory of the companion (`python -m quadlink fly`, 250 Hz real time) and of
    the vehicle, early in the flight and at its end: a leak shows as growth."""
    early_s, total_s = (6.0, 14.0) if quick else (60.0, 600.0)
    with vehicle(lockstep=False) as (vproc, port):
        cmd = [sys.executable, "-m", "quadlink", "fly", "--connect", f"udpout:127.0.0.1:{port}",
               "--scenario", "nominal", "--rate", "250", "--duration", f"{total_s + 30:g}",
               "--no-lockstep", "--quiet", "--takeoff-alt", "1.5", "--hold", "0.5"]
        comp = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                env=ENV, cwd=REPO)
        try:
            # the companion reaches offboard after connect + takeoff; count from its start
            t0 = time.monotonic()
            samples = []
            for t_mark in (early_s, total_s):
                while time.monotonic() - t0 < t_mark:
                    if comp.poll() is not None:
                        raise RuntimeError(f"quadlink fly ended early ({comp.returncode}): {comp.stderr.read()[-2000:]}")
                    time.sleep(0.2)
                samples.append((_rss_mb(comp.pid), _rss_mb(vproc.pid)))
        finally:
            if comp.poll() is None:
                comp.terminate()
                try:
                    comp.wait(10)
                except subprocess.TimeoutExpired:
                    comp.kill()
                    comp.wait()
            comp.stderr.close()
    (c0, v0), (c1, v1) = samples
    tag = f"after {total_s / 60:g} min at 250 Hz" if total_s >= 60 else f"after {total_s:g} s at 250 Hz"
    ref = f"RSS after {early_s / 60:g} min" if early_s >= 60 else f"RSS after {early_s:g} s"
    return [
        Row(f"memory: companion RSS {tag}", "MB", c1, 0.0, ref, c0, "no growth (< 1 MB)", c1 - c0 < 1.0,
            {"growth_mb": c1 - c0}),
        Row(f"memory: vehicle RSS {tag}", "MB", v1, 0.0, ref, v0, "no growth (< 1 MB)", v1 - v0 < 1.0,
            {"growth_mb": v1 - v0}),
    ]


def relay_rows(quick: bool) -> list[Row]:
    from . import relay
    return relay.relay_rows(quick)


SECTIONS = (lockstep_rows, lockstep_budget_rows, realtime_rows, latency_rows, telemetry_rows, memory_rows, relay_rows)
