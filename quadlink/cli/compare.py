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
    from quadlink.cli.simulate import add_setpoint_args
    add_setpoint_args(p)
    p.add_argument("--json", action="store_true", help='print {"results": [...]}')
    p.add_argument("--plot-dir", default=None, metavar="DIR", help="write figures per scenario under DIR")
    p.set_defaults(func=run)


def _fly_all(simulate, pairs):
    """simulate(c, scn) for each pair, in order; the first alone (it loads the engine), the
    others on one thread per usable core (the compiled flight releases the GIL)."""
    import os
    from concurrent.futures import ThreadPoolExecutor
    if not pairs:
        return
    yield simulate(pairs[0][1], pairs[0][0])
    try:
        threads = len(os.sched_getaffinity(0))
    except AttributeError:
        threads = os.cpu_count() or 1
    with ThreadPoolExecutor(max(1, min(threads, len(pairs) - 1))) as pool:
        yield from pool.map(lambda p: simulate(p[1], p[0]), pairs[1:])


def run(args) -> int:
    from quadlink.base.config import ConfigError, check_output_dir, suggest
    from quadlink.base.gains import controller_names
    from quadlink.offline.report import table
    from quadlink.offline.scenarios import load_scenario, scenario_names
    from quadlink.offline.simulate import simulate
    from quadlink.offline.plots import figure_set, plot_targets
    from quadlink.cli.simulate import setpoint_vehicle
    setpoint, vehicle = setpoint_vehicle(args)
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
    total = len(scns) * len(ctrls)
    pairs = [(scn, c) for scn in scns for c in ctrls]
    results = []
    logs: dict = {}
    from quadlink.offline.engine import SharedClock
    shared = {scn.name: SharedClock() for scn in scns}  # a scenario's clock-only inputs, once

    def fly(c, scn):
        if setpoint != "torque":  # (the twin computes its clock inputs as it goes)
            return simulate(c, scn, setpoint=setpoint, vehicle=vehicle)
        return simulate(c, scn, shared=shared[scn.name])

    for k, (scn, c), r in zip(range(total), pairs, _fly_all(fly, pairs)):
        print(f"[{k + 1}/{total}] {c} on {scn.name}", file=sys.stderr, flush=True)
        results.append(r.metrics)
        if not args.plot_dir:
            continue  # (a flight's log is 11 MB: 56 of them kept cost a second of page faults)
        logs.setdefault(scn.name, {})[c] = r.log
        if c == ctrls[-1]:
            paths = figure_set(logs.pop(scn.name), Path(args.plot_dir) / scn.name, title=scn.name,
                               targets=plot_targets(*results[-len(ctrls):]))
            print(f"figures for {scn.name}: {paths[0].parent}/", file=sys.stderr)
    if args.json:
        print(json.dumps({"results": results}))
    else:
        print(table(results))
    return 0
