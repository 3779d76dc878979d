"""`quadlink simulate`: one controller, one scenario, offline (no network)."""
from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

from quadlink.base.gains import SWITCHES, controller_names


def add_parser(sub):
    p = sub.add_parser("simulate", help="fly one controller on one scenario offline",
                       description="Fly one controller through one scenario of configs/scenarios "
                                   "with the paper's model, no network.")
    p.add_argument("--controller", default="absmc-ext", help=f"{', '.join(controller_names())} (default absmc-ext)")
    p.add_argument("--scenario", default="nominal", help="a name in configs/scenarios or a .toml path (default nominal)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="seconds (default: the scenario's)")
    p.add_argument("--switch", choices=SWITCHES, default=None, help="sliding-mode switch function (absmc, absmc-ext)")
    p.add_argument("--gains", default=None, metavar="NAME|FILE",
                   help="controller gains: a TOML in the format of configs/controllers.toml (the keys it leaves "
                        "out keep those defaults), or a name in configs/gains (autopilot: for a real "
                        "autopilot's rate loop)")
    add_setpoint_args(p)
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    p.add_argument("--plot", default=None, metavar="FILE.png", help="write the figures (FILE.png is the 3-D path; the others beside it)")
    p.add_argument("--log", default=None, metavar="FILE.csv", help="write the time series as CSV")
    p.set_defaults(func=run)


def add_setpoint_args(p) -> None:
    """--setpoint and --sim-config (simulate and compare; docs/twin.md)."""
    p.add_argument("--setpoint", default="torque", metavar="torque|rates|attitude",
                   help="what the law's command flies as: torque (default: its moments straight to the "
                        "mixer, the paper's setting), rates or attitude (as the companion sends it, "
                        "through the bundled vehicle's inner loops: docs/twin.md)")
    p.add_argument("--sim-config", default=None, metavar="FILE",
                   help="with --setpoint rates|attitude: the bundled vehicle's sim.toml whose inner-loop "
                        "gains, [imperfections] (rate-loop delay, motor lag, hover parameter error) and "
                        "rate limit are flown (default configs/sim.toml)")


def setpoint_vehicle(args):
    """The checked --setpoint and the twin's vehicle (None for torque)."""
    from quadlink.base.config import ConfigError
    from quadlink.offline.twin import check_setpoint, load_twin_vehicle
    sp = check_setpoint(args.setpoint)
    if sp == "torque":
        if args.sim_config:
            raise ConfigError("--sim-config is the bundled vehicle the law's setpoints fly through: "
                              "it needs --setpoint rates or attitude (torque goes straight to the mixer)")
        return sp, None
    return sp, load_twin_vehicle(args.sim_config)


def run(args) -> int:
    from quadlink.offline.scenarios import load_scenario
    from quadlink.offline.simulate import LOG_FIELDS, simulate
    from quadlink.offline.report import table
    import math
    from quadlink.base.config import ConfigError, check_output_dir
    from quadlink.base.gains import load_gains
    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        raise ConfigError(f"--duration must be a positive finite number of seconds, not {args.duration}")
    setpoint, vehicle = setpoint_vehicle(args)
    scn = load_scenario(args.scenario)
    load_gains(args.controller, args.gains, switch=args.switch)  # before any simulated step
    for flag, out in (("--log", args.log), ("--plot", args.plot)):
        if out:
            check_output_dir(Path(out).parent, flag)  # not after a long simulation
    quiet = args.json

    def progress(t):
        if not quiet and sys.stderr.isatty():
            print(f"\r  simulating {args.controller} on {scn.name}: t = {t:5.1f} s", end="", file=sys.stderr)

    res = simulate(args.controller, scn, duration_s=args.duration, switch=args.switch,
                   gains_path=args.gains, progress=progress, setpoint=setpoint, vehicle=vehicle)
    if not quiet and sys.stderr.isatty():
        print("\r" + " " * 60 + "\r", end="", file=sys.stderr)
    if args.log:
        write_csv(res.log, args.log, LOG_FIELDS)
    if args.plot:
        from quadlink.offline.plots import figure_set, plot_path, plot_targets
        out = Path(args.plot)
        plot_path({args.controller: res.log}, out, scn.name)
        figure_set({args.controller: res.log}, out.parent / (out.stem + "_figures"), title=scn.name,
                   targets=plot_targets(res.metrics))
    if args.json:
        print(json.dumps(res.metrics))
    else:
        print(table([res.metrics]))
        if res.metrics.get("crash"):
            print(f"crash: {res.metrics['crash']}")
        if args.plot:
            print(f"figures: {args.plot} and {Path(args.plot).parent / (Path(args.plot).stem + '_figures')}/")
        if args.log:
            print(f"log: {args.log}")
    return 0


def write_csv(log: dict, path, fields) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cols = [log[f] for f in fields]
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(fields)
        for i in range(len(cols[0])):
            w.writerow([f"{c[i]:.9g}" for c in cols])
