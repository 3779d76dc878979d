"""`quadlink demo`: the whole system in one command, no arguments needed.

Starts the bundled vehicle in the background (a thread of this process, lockstep, free
loopback ports), flies the paper's helix with the extended adaptive controller over
MAVLink/UDP exactly as `quadlink fly` would against PX4 (arm, take off, offboard, trajectory,
hold, land, disarm), prints the metrics table beside the same flight offline, writes the
figures, and stops the vehicle. About 10-20 s of wall time on a laptop.
"""
from __future__ import annotations

import socket
import time
from pathlib import Path

from quadlink.base.gains import controller_names


def add_parser(sub):
    p = sub.add_parser("demo", help="fly the paper's helix against the bundled vehicle (no setup needed)",
                       description="Start the bundled MAVLink vehicle in the background (lockstep), "
                                   "fly the paper's helix with a controller over MAVLink, print the "
                                   "metrics and write the figures. No arguments needed.")
    p.add_argument("--controller", default="absmc-ext", help=f"{', '.join(controller_names())} (default absmc-ext)")
    p.add_argument("--scenario", default="disturbed_unknown_drag",
                   help="vehicle truth, disturbance and helix (default disturbed_unknown_drag: "
                        "the controller is told the wrong drag and must learn it)")
    p.add_argument("--setpoint", choices=("rates", "attitude", "torque"), default="rates",
                   help="setpoint level (default rates, as against PX4)")
    p.add_argument("--rate", type=float, default=100.0, metavar="HZ", help="setpoint rate (default 100; 1000/N)")
    p.add_argument("--out", default="quadlink-demo", metavar="DIR",
                   help="log and figure directory (default ./quadlink-demo)")
    p.add_argument("--no-offline", action="store_true", help="skip the offline comparison row")
    p.add_argument("--json", action="store_true", help="print the flight's metrics as JSON")
    p.set_defaults(func=run)


def _dead_port() -> int:
    """A port nobody listens on: where the vehicle sends until the companion speaks."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def run(args) -> int:
    import dataclasses
    import json

    from quadlink.cli.fly import Console, loop_line
    from quadlink.cli.plot import plot_dir
    from quadlink.cli.sim import make_server
    from quadlink.base.config import ConfigError, check_output_dir
    from quadlink.base.gains import load_gains
    from quadlink.base.timing import check_control_rate
    from quadlink.companion.flyconfig import LawConfig, LinkConfig, LogConfig
    from quadlink.companion.missionconfig import MissionConfig
    from quadlink.companion.offboard import FlyConfig, fly
    from quadlink.offline.report import table
    from quadlink.offline.scenarios import load_scenario

    scn = load_scenario(args.scenario)
    load_gains(args.controller)  # a bad name fails here, before anything starts
    out = check_output_dir(args.out, "--out")
    con = Console()
    try:  # every flight setting is checked before the vehicle binds a port
        mission = MissionConfig(setpoint=args.setpoint, rate_hz=args.rate, duration_s=scn.timing.duration_s,
                                hold_s=1.0)
    except ValueError as e:  # the demo's one number of the mission's (--setpoint has choices)
        raise ConfigError(f"--rate: {e}") from None
    cfg = FlyConfig(trajectory=scn.trajectory, trajectory_name=f"the {scn.name} helix",
                    model=scn.model, scenario=scn, link=LinkConfig(url="udpout:127.0.0.1:0"),
                    law=LawConfig(controller=args.controller), mission=mission,
                    steady_from_s=scn.timing.steady_from_s, log=LogConfig(dir=out),
                    notice=con.notice, status=con.status)
    # the bundled vehicle advances its physics 1/rate per setpoint and the offline flight beside
    # it runs the controller every n-th physics step: a rate that does not divide it flies neither
    check_control_rate(args.rate, scn.timing.physics_rate_hz, where=lambda key: "--rate")
    wall0 = time.perf_counter()
    dead = _dead_port()
    server = make_server(None, scn.name, lockstep=True, api_bind_port=0, gcs_bind_port=0,
                         api_remote_port=dead, gcs_remote_port=dead)
    server.start()
    con.notice(f"bundled vehicle running (lockstep, scenario {scn.name}) on 127.0.0.1:"
               f"{server.ports['api']} (API) and :{server.ports['gcs']} (GCS)")
    try:
        cfg = dataclasses.replace(cfg, link=LinkConfig(url=f"udpout:127.0.0.1:{server.ports['api']}"))
        res = fly(cfg)
    finally:
        con.done()
        server.stop()
    rows = []
    if res.metrics is not None:
        m = dict(res.metrics)
        m["scenario"] = f"{scn.name} (MAVLink)"
        rows.append(m)
    if not args.no_offline and res.metrics is not None:
        from quadlink.offline.simulate import simulate
        offline_scn = dataclasses.replace(scn, timing=dataclasses.replace(scn.timing, control_rate_hz=args.rate))
        off = simulate(args.controller, offline_scn).metrics
        off = dict(off, scenario=f"{scn.name} (offline)")
        rows.append(off)
    figs = plot_dir(out) if res.log is not None else []
    if args.json:
        print(json.dumps(res.metrics))
    else:
        print()
        if rows:
            from quadlink.offline.report import sent_note, truth_note
            print(table(rows))
            for note in (sent_note(rows[0]), truth_note(rows[0])):
                if note:
                    print(note)
        print(f"\noutcome: {res.outcome.name.lower()} (exit {res.exit_code}): {res.reason}")
        if res.loop.get("ticks"):
            print(loop_line(res.loop))
        if len(rows) == 2:
            print("(offline: the same controller at the same rate with no network; its disturbance "
                  "clock starts at the helix, the vehicle's at power-on, so the two differ a little)")
        print(f"log: {out}/ (flight.csv, flight.tlog, metrics.json, events.log)")
        if figs:
            print(f"figures: {Path(figs[0]).parent}/ ({', '.join(Path(f).name for f in figs)})")
        print(f"demo took {time.perf_counter() - wall0:.1f} s")
    return res.exit_code
