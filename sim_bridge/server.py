"""The bundled vehicle served over its links: `VehicleServer` (pacing, lockstep, threads).

The vehicle itself is `SimVehicle` (sim_bridge/sim_vehicle.py, no I/O) and the transports
are sim_bridge/links.py; both are importable from here too. The links are those of the
personality's SITL:
- PX4 (ARCHITECTURE.md): link "api" binds api_bind_port (14580) and sends to api_remote_port
  (14540), link "gcs" binds gcs_bind_port (18570) and sends to gcs_remote_port (14550).
- ArduPilot (ArduCopter SITL): link "api" is MAVLink over TCP, a server on tcp_port (5760;
  one client at a time, a new connection replaces the old one), link "gcs" is UDP from
  udp_bind_port (any free port) to udp_remote_port (14550).

Pacing:
- real time (default) and --speed X: 4 ms of simulation per tick, ticks at absolute
  deadlines t0 + k * 4 ms / X; between ticks select.select waits on the sockets (sub-ms
  timeouts are honoured, docs/performance.md), so an idle vehicle sleeps. A tick more than 0.25 s
  late resynchronises instead of bursting (counted).
- --lockstep: every received SET_ATTITUDE_TARGET / SET_POSITION_TARGET_LOCAL_NED /
  SET_ACTUATOR_CONTROL_TARGET (valid or not, any mode) advances the simulation by
  1/QL_LOCKSTEP_HZ, then the telemetry due in that period is sent once, plus ATTITUDE and
  LOCAL_POSITION_NED on the link the setpoint came from, all stamped with simulation time.
  After `lockstep_fallback_s` (1 s) of wall time without a setpoint it paces in real time
  until the next setpoint, so failsafes still fire.
"""
from __future__ import annotations

import select
import socket
import sys
import threading
import time

from quadlink.base.stats import Distribution

from .autopilot import SETPOINT_MSG_TYPES
from .links import DATAGRAM_MAX, LinkStats, TcpLink, UdpLink, discard_partial_frame, make_links  # noqa: F401
from .sim_vehicle import STEPS_PER_TICK, SimVehicle  # noqa: F401
from .vehicle_config import PHYSICS_RATE_HZ, SimConfig

LOCKSTEP_FORCED = ("ATTITUDE", "LOCAL_POSITION_NED")
RESYNC_LATE_S = 0.25


class VehicleServer:
    """The vehicle on two UDP links. `run()` in the foreground, or `start()` a thread."""

    def __init__(self, cfg: SimConfig, *, speed: float = 1.0, lockstep: bool = False,
                 signing_key: bytes | None = None, on_status=None, clock=time.monotonic):
        if not (speed > 0.0 and speed < 1e6):
            raise ValueError(f"--speed must be a positive number, not {speed!r}")
        if lockstep and speed != 1.0:
            raise ValueError("--speed and --lockstep exclude each other")
        self.cfg = cfg
        self.speed = speed
        self.lockstep = lockstep
        self.on_status = on_status
        self.clock = clock
        self.vehicle = SimVehicle(cfg, time.time())
        self.links = make_links(cfg, signing_key)
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._stop = threading.Event()
        self._thread = None
        self._lock = threading.Lock()
        # measurements
        self.lateness_s = Distribution()  # constant memory over any run (quadlink.base.stats)
        self.ticks = 0
        self.resyncs = 0
        self.lockstep_steps = 0
        self.fallback_ticks = 0
        self.t_wall0 = None
        self.error: BaseException | None = None

    @property
    def ports(self) -> dict:
        return {name: link.port for name, link in self.links.items()}

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> "VehicleServer":
        self._thread = threading.Thread(target=self._run_thread, name="quadlink-sim", daemon=True)
        self._thread.start()
        return self

    def _run_thread(self) -> None:
        try:
            self.run()
        except BaseException as e:  # reported by stop(), never lost
            self.error = e

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None
        self.close()
        if self.error is not None:
            err, self.error = self.error, None
            raise RuntimeError(f"vehicle thread failed: {err!r}") from err

    def close(self) -> None:
        for link in self.links.values():
            link.close()
        for s in (self._wake_r, self._wake_w):
            try:
                s.close()
            except OSError:
                pass

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    # ------------------------------------------------------------------ the loop

    def run(self, duration_s: float | None = None) -> None:
        """Serve until stop() (or `duration_s` of wall time). KeyboardInterrupt propagates."""
        clock = self.clock
        veh = self.vehicle
        tick_wall = STEPS_PER_TICK / PHYSICS_RATE_HZ / self.speed
        fallback = self.cfg.timing.lockstep_fallback_s
        spin = self.cfg.timing.spin_s
        status_every = self.cfg.timing.status_interval_s
        t0 = self.t_wall0 = clock()
        end = t0 + duration_s if duration_s is not None else float("inf")
        next_deadline = t0
        last_sp = t0
        realtime_prev = not self.lockstep
        next_status = t0 + status_every
        status_mark = (t0, veh.now)
        with self._lock:  # the power-on telemetry (HEARTBEAT ...), even before a lockstep setpoint
            veh.telemetry()
            self._flush()
        while not self._stop.is_set():
            now_w = clock()
            if now_w >= end:
                break
            realtime = (not self.lockstep) or (now_w - last_sp > fallback)
            if realtime and not realtime_prev:
                next_deadline = now_w
            realtime_prev = realtime
            if realtime and now_w >= next_deadline:
                with self._lock:
                    veh.advance(STEPS_PER_TICK)
                    veh.telemetry()
                    self._flush()
                self.ticks += 1
                if self.lockstep:
                    self.fallback_ticks += 1
                self.lateness_s.add(now_w - next_deadline)
                next_deadline += tick_wall
                now_w = clock()
                if now_w - next_deadline > RESYNC_LATE_S:
                    self.resyncs += 1
                    next_deadline = now_w
            if now_w >= next_status:
                if self.on_status is not None:
                    self.on_status(self._status_line(now_w, status_mark))
                status_mark = (now_w, veh.now)
                next_status = now_w + status_every
            wake_at = min(next_deadline - spin if realtime else last_sp + fallback, next_status, end)
            timeout = max(0.0, wake_at - now_w)
            owner = {self._wake_r: None}
            for link in self.links.values():  # a TCP link's client comes and goes
                for sock in link.selectables():
                    owner[sock] = link
            try:
                readable, _, _ = select.select(list(owner), [], [], timeout)
            except InterruptedError:
                continue
            ready = []
            for sock in readable:
                link = owner[sock]
                if link is None:
                    try:
                        self._wake_r.recv(64)
                    except OSError:
                        pass
                elif link not in ready:
                    ready.append(link)
            for s in ready:
                for msg in s.receive():
                    with self._lock:
                        n_err = veh.handler_errors
                        veh.handle(msg, s.name)
                        if veh.handler_errors != n_err:
                            print(f"quadlink sim: internal error (vehicle kept running):\n{veh.last_error}",
                                  file=sys.stderr, flush=True)
                        if self.lockstep and msg.get_type() in SETPOINT_MSG_TYPES:
                            veh.advance(veh.ap.lockstep_steps)
                            veh.telemetry(s.name, LOCKSTEP_FORCED)
                            self.lockstep_steps += 1
                            last_sp = clock()
                        self._flush()
            if spin > 0.0 and realtime and not readable:
                while clock() < next_deadline:
                    pass

    def _flush(self) -> None:
        # one batch per link (UDP: one datagram per batch, see UdpLink.send_batch), in order
        per_link = {name: [] for name in self.links}
        for link_name, msg in self.vehicle.drain():
            if link_name is None:
                for out in per_link.values():
                    out.append(msg)
            else:
                per_link[link_name].append(msg)
        for name, out in per_link.items():
            if out:
                link = self.links[name]
                if link.kind == "udp":
                    link.send_batch(out)
                else:
                    for msg in out:
                        link.send(msg)

    # ------------------------------------------------------------------ reporting

    def brownout(self) -> None:
        """Restart the autopilot in flight (a test hook, thread-safe): see SimVehicle.brownout."""
        with self._lock:
            self.vehicle.brownout()

    def pacing(self) -> dict:
        """Lateness of real-time ticks against their absolute deadlines [s] (quantiles to 2 %)."""
        lat = self.lateness_s
        if not len(lat):
            return {"ticks": self.ticks, "p50_s": 0.0, "p99_s": 0.0, "max_s": 0.0, "resyncs": self.resyncs}
        return {"ticks": self.ticks, "p50_s": lat.quantile(0.5), "p99_s": lat.quantile(0.99),
                "max_s": lat.max, "resyncs": self.resyncs}

    def _status_line(self, now_w: float, mark) -> str:
        w0, s0 = mark
        rtf = (self.vehicle.now - s0) / max(1e-9, now_w - w0)
        api, gcs = self.links["api"].stats, self.links["gcs"].stats
        p = self.pacing()
        extra = f" lockstep steps={self.lockstep_steps}" if self.lockstep else f" late p99={1e3 * p['p99_s']:.2f}ms"
        sig = ""
        if api.bad_signatures or gcs.bad_signatures:
            sig = f" badsig={api.bad_signatures + gcs.bad_signatures}"
        n_peers = len(getattr(self.links["gcs"], "peers", ()))
        peers = f" peers={n_peers}" if n_peers > 1 else ""
        return (f"{self.vehicle.ap.status_line()} x{rtf:.2f} "
                f"api rx/tx={api.rx_msgs}/{api.tx_msgs} gcs rx/tx={gcs.rx_msgs}/{gcs.tx_msgs}{peers}{extra}{sig}")
