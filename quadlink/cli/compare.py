"""`quadlink compare`: every controller on a scenario (or all), side by side, with figures."""
from __future__ import annotations

import json
import sys
from pathlib import Path


def add_parser(sub):
    p = sub.add_parser("compare", help="every controller on one scenario or all, side by side",
                       description="Fly every controller (bsc, absmc, absmc-ext, absmc-bias, "
                                   "pid, se3, l1-se3, absmc-robust) offline on a scenario (or "
                                   "all), print a table and optionally write figures.")
    p.add_argument("--scenario", default="all", help="a scenario name, or 'all' (default)")
    p.add_argument("--controllers", default=None, help="comma-separated subset (default: all)")
    p.add_argument("--json", action="store_true", help='print {"results": [...]}')
    p.add_argument("--plot-dir", default=None, metavar="DIR", help="write figures per scenario under DIR")
    p.set_defaults(func=run)


def run(args) -> int:
    from quadlink.base.config import ConfigError, check_output_dir, suggest
    from quadlink.base.gains import controller_names
    from quadlink.offline.report import table
    from quadlink.offline.scenarios import load_scenario, scenario_names
    from quadlink.offline.simulate import simulate
    from quadlink.offline.plots import figure_set, plot_targets
    names = scenario_names() if args.scenario == "all" else [args.scenario]
    ctrls = list(controller_names())
    if args.controllers:
        ctrls = [c.strip() for c in args.controllers.split(",") if c.strip()]
        if not ctrls:
            raise ConfigError(f"--controllers {args.controllers!r} names no controller; "
                              f"valid: {', '.join(controller_names())}")
        for c in ctrls:
            if c not in controller_names():
                raise ConfigError(f"unknown controller {c!r}{suggest(c, controller_names())}")
    scns = [load_scenario(n) for n in names]  # validate everything before flying anything
    if args.plot_dir:
        check_output_dir(args.plot_dir, "--plot-dir")
    results = []
    total = len(scns) * len(ctrls)
    for scn in scns:
        logs = {}
        for c in ctrls:
            print(f"[{len(results) + 1}/{total}] {c} on {scn.name} ...", file=sys.stderr, flush=True)
            r = simulate(c, scn)
            results.append(r.metrics)
            logs[c] = r.log
        if args.plot_dir:
            paths = figure_set(logs, Path(args.plot_dir) / scn.name, title=scn.name,
                               targets=plot_targets(results[-1]))
            print(f"figures for {scn.name}: {paths[0].parent}/", file=sys.stderr)
    if args.json:
        print(json.dumps({"results": results}))
    else:
        print(table(results))
    return 0
