"""`quadlink sweep`: a Monte Carlo robustness sweep (configs/sweeps/*.toml) on local cores or
a Dask cluster, results as a Parquet dataset; `--replay DIR ID` re-flies one flight."""
from __future__ import annotations

import json
import os
import re
import signal
import sys
from pathlib import Path

EXIT_INTERRUPTED = 130


def add_parser(sub):
    p = sub.add_parser("sweep", help="Monte Carlo robustness sweep of the controllers",
                       description="Fly every controller of a sweep spec on many sampled vehicles "
                                   "(mass, inertia, drag, disturbance, noise, delay, rate, start, "
                                   "trajectory, gains) and summarise who keeps the track. "
                                   "Rows go to DIR/flights/*.parquet as flights finish.")
    p.add_argument("spec", nargs="?", default=None, metavar="SPEC",
                   help="a name in configs/sweeps (e.g. robustness) or a .toml path")
    p.add_argument("--flights", type=int, default=None, metavar="N", help="fly N flights (default: the spec's)")
    p.add_argument("--out", default=None, metavar="DIR", help="output directory (default runs/sweep-NAME)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="local worker processes (default: every usable core)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on an existing Dask cluster, e.g. tcp://HOST:8786")
    p.add_argument("--resume", action="store_true", help="complete the sweep in --out, flying only what is missing")
    p.add_argument("--threshold", type=float, default=None, metavar="M",
                   help="success threshold on steady RMS error [m] (default: the spec's, 0.05)")
    p.add_argument("--no-plots", action="store_true", help="write no figures")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--replay", nargs=2, default=None, metavar=("DIR", "ID"),
                   help="re-fly flight ID of the sweep in DIR offline and draw its figures")
    p.add_argument("--controller", default=None, help="with --replay: only this controller")
    p.set_defaults(func=run)


def _usable_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def check_scheduler(address: str) -> str:
    from quadlink.base.config import ConfigError
    if not re.fullmatch(r"(tcp|tls|ws|wss|inproc|ucx)://[^\s/]+(:\d+)?", address):
        raise ConfigError(f"--scheduler {address!r}: expected a Dask scheduler address like "
                          f"tcp://HOST:8786")
    return address


def run(args) -> int:
    from quadlink.base.config import ConfigError, check_output_dir
    if args.replay:
        return run_replay(args)
    if args.spec is None:
        raise ConfigError("give a sweep SPEC (a name in configs/sweeps or a .toml path), or --replay DIR ID")
    from quadlink.sweep.spec import load_spec
    if args.flights is not None and args.flights < 1:
        raise ConfigError(f"--flights must be at least 1, got {args.flights}")
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers must be at least 1, got {args.workers}")
    if args.threshold is not None and not args.threshold > 0:
        raise ConfigError(f"--threshold must be a positive number of metres, got {args.threshold}")
    if args.scheduler:
        check_scheduler(args.scheduler)
        if args.workers is not None:
            raise ConfigError("--workers sets local processes; with --scheduler the cluster's workers fly")
    spec = load_spec(args.spec, flights=args.flights)
    out = Path(args.out) if args.out else Path("runs") / f"sweep-{spec.name}"
    check_output_dir(out, "--out")
    return fly_sweep(spec, out, workers=args.workers or _usable_cores(), scheduler=args.scheduler,
                     resume=args.resume, threshold=args.threshold, plots=not args.no_plots,
                     as_json=args.json)


def fly_sweep(spec, out: Path, *, workers: int, scheduler, resume: bool, threshold, plots: bool,
              as_json: bool) -> int:
    from quadlink.sweep import storage
    from quadlink.sweep.progress import Progress
    from quadlink.sweep.runner import ENGINE, SweepError, run_sweep
    from quadlink.sweep.summary import summarize, text
    th = spec.success_steady_rms_m if threshold is None else threshold
    where = scheduler or f"{workers} local worker{'s' if workers != 1 else ''}"
    print(f"quadlink sweep {spec.name}: {spec.flights} flights x {len(spec.controllers)} controllers "
          f"on {where} ({ENGINE} engine) -> {out}", file=sys.stderr, flush=True)
    bar = Progress(spec.flights, spec.controllers, th)
    if resume and storage.check_sweep(out, spec, resume=True):  # the spec first: nothing read before
        prior = storage.read_rows(out, spec).to_pylist()
        bar.count(prior)
        bar.done = bar.done0 = len({r["flight_id"] for r in prior if r["flight_id"] < spec.flights})
    previous = signal.signal(signal.SIGTERM, _stop)  # a batch system's stop (scancel): as Ctrl-C
    try:
        outcome = run_sweep(spec, out, workers=workers, scheduler=scheduler, resume=resume, progress=bar)
    except SweepError as e:
        bar.close()
        print(f"quadlink sweep: error: {e}", file=sys.stderr)
        return 1
    finally:
        signal.signal(signal.SIGTERM, previous)
    bar.close()
    if outcome.skipped:
        print(f"resumed: {outcome.skipped} flights were done already, {outcome.flown} flown now",
              file=sys.stderr)
    import pyarrow.compute as pc
    table = storage.read_rows(out, spec)
    table = table.filter(pc.less(table.column("flight_id"), spec.flights))  # a shortened --flights
    summary = summarize(table, spec, th)
    summary.update(interrupted=outcome.interrupted, wall_s=outcome.wall_s, flown_now=outcome.flown,
                   engine=ENGINE, out=str(out))
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    paths = []
    if plots and table.num_rows:
        from quadlink.sweep.plots import figures
        paths = figures(table, spec, out, th)
    if as_json:
        print(json.dumps(summary))
    else:
        print(text(summary))
        print(f"rows: {storage.parts_dir(out)}/ (Parquet); summary: {out / 'summary.json'}"
              + (f"; figures: {', '.join(str(p) for p in paths)}" if paths else ""))
    if outcome.interrupted:
        print(f"quadlink sweep: interrupted; {summary['flights']} of {spec.flights} flights are kept "
              f"in {out}; finish with: quadlink sweep {spec.path or spec.name} --out {out} --resume",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    return 0


def _stop(signum, frame):
    raise KeyboardInterrupt


def run_replay(args) -> int:
    from quadlink.base.config import ConfigError
    from quadlink.offline.plots import figure_set
    from quadlink.offline.report import table
    from quadlink.sweep.replay import replay
    out, fid = Path(args.replay[0]), args.replay[1]
    try:
        flight_id = int(fid)
    except ValueError:
        raise ConfigError(f"--replay {out} {fid}: the flight ID must be an integer") from None
    done = replay(out, flight_id, [args.controller] if args.controller else None)
    fig_dir = out / f"replay-{flight_id}"
    if not args.no_plots:
        figure_set({r.controller: r.result.log for r in done}, fig_dir, title=f"flight {flight_id}",
                   targets=done[0].result.metrics["true_drag_over_inertia"])
    differs = {r.controller: r.differs for r in done if r.differs}
    missing = [r.controller for r in done if r.stored is None]
    if args.json:
        print(json.dumps({"flight_id": flight_id, "rows": {r.controller: r.row for r in done},
                          "equal_to_dataset": not differs and not missing, "differs": differs,
                          "not_in_dataset": missing,
                          "figures": None if args.no_plots else str(fig_dir)}, default=str))
    else:
        print(table([r.result.metrics for r in done]))
        for r in done:
            state = ("not in the dataset (not flown yet)" if r.stored is None else
                     "equal to its row" if not r.differs else f"DIFFERS from its row in {', '.join(r.differs)}")
            print(f"{r.controller}: {state}")
        if not args.no_plots:
            print(f"figures: {fig_dir}/")
    if differs:
        print("quadlink sweep --replay: the replay differs from the dataset: the configs or the "
              "engine changed since the sweep", file=sys.stderr)
        return 1
    return 0
