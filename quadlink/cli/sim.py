"""`quadlink sim`: run the bundled software vehicle (the paper's dynamics behind a PX4-like or
ArduCopter-like autopilot on MAVLink) in the foreground until Ctrl-C.

    quadlink sim [--autopilot px4|ardupilot] [--config FILE] [--scenario NAME]
                 [--speed X | --lockstep] [--signing-key FILE]
                 PX4:       [--api-port N] [--api-remote-port N] [--gcs-port N] [--gcs-remote-port N]
                 ArduPilot: [--tcp-port N] [--udp-port N] [--udp-remote-port N]

`make_server(...)` builds the same vehicle for tests (in a thread: `server.start()`), and
`python -m quadlink.cli.sim ...` runs it as a child process; it prints one line once its links
are bound (port 0 = any free port): "quadlink sim: ready api=PORT gcs=PORT ..." as PX4,
"quadlink sim: ready tcp=PORT udp=PORT ..." as ArduPilot.
"""
from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import threading
import time

os.environ.setdefault("MAVLINK20", "1")

from quadlink.base.config import ConfigError  # noqa: E402

PORT_OPTIONS = (("api_port", "api_bind_port"), ("api_remote_port", "api_remote_port"),
                ("gcs_port", "gcs_bind_port"), ("gcs_remote_port", "gcs_remote_port"),
                ("tcp_port", "tcp_port"), ("udp_port", "udp_bind_port"),
                ("udp_remote_port", "udp_remote_port"),
                ("bind_host", "bind_host"), ("remote_host", "remote_host"))
# Port settings that only one personality has (the other one's links do not use them)
PERSONALITY_PORTS = {"px4": ("api_bind_port", "api_remote_port", "gcs_bind_port", "gcs_remote_port"),
                     "ardupilot": ("tcp_port", "udp_bind_port", "udp_remote_port")}


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "sim", help="run the bundled MAVLink vehicle (PX4 or ArduCopter SITL ports)",
        description="Run the bundled software vehicle: the paper's quadrotor dynamics behind a "
                    "PX4-like (default) or ArduCopter-like autopilot on MAVLink. QGroundControl, "
                    "MAVProxy, MAVSDK and pymavlink connect to it as to PX4 SITL (UDP 14540/14550) "
                    "or ArduPilot SITL (TCP 5760, UDP to 14550). Ctrl-C stops it.")
    _add_arguments(p)
    p.set_defaults(func=run)
    return p


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), default=None,
                   help="the autopilot the vehicle behaves as on MAVLink (default: the config's "
                        "`autopilot`, px4); see docs/autopilots.md")
    p.add_argument("--config", metavar="FILE", help="vehicle-side settings (default configs/sim.toml)")
    p.add_argument("--scenario", metavar="NAME",
                   help="true vehicle, disturbance and wind of configs/scenarios/NAME.toml (or a path)")
    t = p.add_mutually_exclusive_group()
    t.add_argument("--speed", type=float, default=1.0, metavar="X",
                   help="run X times faster than real time (default 1)")
    t.add_argument("--lockstep", action="store_true",
                   help="each received setpoint advances the simulation by 1/QL_LOCKSTEP_HZ")
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing key file (32 raw bytes, 64 hex digits, or a passphrase "
                        "line as MAVProxy's `signing setup`): sign everything sent, drop frames "
                        "unsigned (except HEARTBEAT, RADIO_STATUS), badly signed or replayed")
    p.add_argument("--api-port", type=int, metavar="N", help="API link bind port (default 14580)")
    p.add_argument("--api-remote-port", type=int, metavar="N",
                   help="API link sends here until someone speaks (default 14540)")
    p.add_argument("--gcs-port", type=int, metavar="N", help="GCS link bind port (default 18570)")
    p.add_argument("--gcs-remote-port", type=int, metavar="N",
                   help="GCS link sends here until someone speaks (default 14550)")
    p.add_argument("--tcp-port", type=int, metavar="N",
                   help="ArduPilot: MAVLink over TCP listens here (default 5760)")
    p.add_argument("--udp-port", type=int, metavar="N",
                   help="ArduPilot: the UDP link binds here (default 0: any free port)")
    p.add_argument("--udp-remote-port", type=int, metavar="N",
                   help="ArduPilot: the UDP link sends here until someone speaks (default 14550)")
    p.add_argument("--bind-host", metavar="HOST", help="address both links bind (default 127.0.0.1)")
    p.add_argument("--remote-host", metavar="HOST", help="default destination host (default 127.0.0.1)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds of wall time")
    p.add_argument("--quiet", action="store_true", help="no periodic status line")


def make_server(config: str | None = None, scenario: str | None = None, *, autopilot: str | None = None,
                speed: float = 1.0, lockstep: bool = False, signing_key_file: str | None = None,
                on_status=None, **ports):
    """The vehicle, bound and ready (not yet running). `autopilot`: "px4" or "ardupilot"
    (default: the config's). `ports`: bind_host, remote_host and, for PX4, api_bind_port,
    api_remote_port, gcs_bind_port, gcs_remote_port; for ArduPilot, tcp_port, udp_bind_port,
    udp_remote_port."""
    from sim_bridge.server import VehicleServer
    from sim_bridge.vehicle_config import AUTOPILOTS, load_sim_config

    from quadlink.mavlink.signing import load_key
    cfg = load_sim_config(config)
    if autopilot is not None:
        if autopilot not in AUTOPILOTS:
            raise ConfigError(f"unknown autopilot {autopilot!r}; valid: {', '.join(AUTOPILOTS)}")
        cfg = cfg.with_autopilot(autopilot)
    for other, keys in PERSONALITY_PORTS.items():
        given = [k for k in keys if k in ports]
        if other != cfg.autopilot and given:
            opts = ", ".join("--" + _option_of(k) for k in given)
            mine = ", ".join("--" + _option_of(k) for k in PERSONALITY_PORTS[cfg.autopilot])
            raise ConfigError(f"{opts}: {other} links, but the vehicle is {cfg.autopilot} "
                              f"(its links: {mine})")
    if scenario:
        cfg = apply_scenario(cfg, scenario)
    if ports:
        try:
            cfg = cfg.with_ports(**ports)
        except (TypeError, ValueError) as e:
            flags = [f"--{_option_of(k)}" for k in ports if str(e).startswith(k)]
            raise ConfigError(f"{flags[0] if flags else 'bad port option'}: {e}") from None
    key = load_key(signing_key_file) if signing_key_file else None  # ConfigError says why not
    if not (speed > 0.0 and math.isfinite(speed)):
        raise ConfigError(f"--speed must be a finite number > 0 (times real time), not {speed}")
    try:
        return VehicleServer(cfg, speed=speed, lockstep=lockstep, signing_key=key, on_status=on_status)
    except OSError as e:
        raise ConfigError(str(e)) from None


def _option_of(setting: str) -> str:
    return next(opt for opt, key in PORT_OPTIONS if key == setting).replace("_", "-")


def apply_scenario(cfg, name: str):
    """The vehicle config with the true vehicle, disturbance and wind of configs/scenarios/NAME.toml
    (or a path), loaded and validated by quadlink.offline.scenarios. The scenario's [true_vehicle]
    overrides apply on top of the config's own vehicle file; its reference, noise and timing
    belong to the offline simulation and the companion, not to the vehicle."""
    import dataclasses

    from sim_bridge.params import VehicleParams

    from quadlink.base.config import build_dataclass, load_toml
    from quadlink.offline.scenarios import load_scenario
    sc = load_scenario(name)
    overrides = load_toml(sc.path).get("true_vehicle", {}) if sc.path else {}
    truth = build_dataclass(VehicleParams, overrides, sc.path, "true_vehicle", base=cfg.vehicle)
    return dataclasses.replace(cfg, vehicle=truth, disturbance_table=sc.disturbance_table,
                               wind_table=sc.wind_table,
                               scenario_name=sc.name)


def run(args) -> int:
    ports = {dst: getattr(args, src) for src, dst in PORT_OPTIONS if getattr(args, src, None) is not None}
    quiet = args.quiet
    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        raise ConfigError(f"--duration must be a positive finite number of seconds, not {args.duration}")

    def status(line: str) -> None:
        if not quiet:
            _print(line)

    server = make_server(args.config, args.scenario, autopilot=args.autopilot, speed=args.speed,
                         lockstep=args.lockstep, signing_key_file=args.signing_key, on_status=status,
                         **ports)
    print(ready_line(server, args), flush=True)
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _sigterm)
    t0 = time.monotonic()
    try:
        server.run(args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    _print(summary(server, time.monotonic() - t0))
    return 0


def ready_line(server, args) -> str:
    lk, cfg = server.cfg.links, server.cfg
    timing = "lockstep" if args.lockstep else f"speed x{args.speed:g}"
    imperfect = cfg.imperfections.describe()
    tail = (f"{timing}; scenario {cfg.scenario_name or 'none'}"
            f"{'; signing on' if args.signing_key else ''}"
            f"{'; imperfections: ' + imperfect if imperfect else ''})")
    if cfg.autopilot == "ardupilot":
        return (f"quadlink sim: ready tcp={server.ports['api']} udp={server.ports['gcs']} "
                f"(ArduCopter; MAVLink over TCP on {lk.bind_host}:{server.ports['api']}, "
                f"udp -> {lk.remote_host}:{lk.udp_remote_port}; {tail}")
    return (f"quadlink sim: ready api={server.ports['api']} gcs={server.ports['gcs']} "
            f"(api -> {lk.remote_host}:{lk.api_remote_port}, gcs -> {lk.remote_host}:{lk.gcs_remote_port}; "
            f"{tail}")


def _print(line: str) -> None:
    try:
        print(line, flush=True)
    except BrokenPipeError:  # stdout piped into e.g. `head`: the vehicle keeps running quietly
        pass


def _sigterm(signum, frame):
    raise KeyboardInterrupt


def summary(server, wall_s: float) -> str:
    v = server.vehicle
    p = server.pacing()
    line = (f"quadlink sim: stopped after {wall_s:.1f} s wall, {v.now:.1f} s simulated "
            f"(x{v.now / max(wall_s, 1e-9):.2f}); real-time ticks {p['ticks']}, "
            f"lateness p50 {1e3 * p['p50_s']:.2f} ms p99 {1e3 * p['p99_s']:.2f} ms max {1e3 * p['max_s']:.1f} ms, "
            f"resyncs {p['resyncs']}")
    if server.lockstep:
        line += (f"; lockstep steps {server.lockstep_steps} ({server.lockstep_steps / max(wall_s, 1e-9):.0f}/s "
                 f"averaged over the run), real-time fallback ticks {server.fallback_ticks}")
    s = v.ap.stats
    return line + f"; setpoints ok/rejected {s.setpoints_accepted}/{s.setpoints_rejected}"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m quadlink.cli.sim", description=__doc__.splitlines()[0])
    _add_arguments(p)
    args = p.parse_args(argv)
    try:
        return run(args)
    except ConfigError as e:
        print(f"quadlink sim: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
