"""`quadlink sweep`: a Monte Carlo robustness sweep (configs/sweeps/*.toml) on local cores or
a Dask cluster, results as a Parquet dataset; `--replay DIR ID` re-flies one flight."""
from __future__ import annotations

import dataclasses
import json
import os
import re
import shlex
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
                   help="a name in configs/sweeps (e.g. robustness) or a .toml path (with --resume: "
                        "optional, the one --out was made from)")
    p.add_argument("--flights", type=int, default=None, metavar="N",
                   help="fly N flights (default: the spec's; with --resume: the sweep's, and N only extends it)")
    p.add_argument("--out", default=None, metavar="DIR", help="output directory (default runs/sweep-NAME)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="local worker processes (default: every usable core)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on an existing Dask cluster, e.g. tcp://HOST:8786")
    p.add_argument("--resume", action="store_true",
                   help="complete the sweep in --out (its own spec and flight count), flying only what is missing")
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
    if args.replay:
        return run_replay(args)
    with Interrupts() as stop:
        return _sweep(args, stop)


def _sweep(args, stop) -> int:
    from quadlink.base.config import ConfigError, check_output_dir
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
    spec, out, notes = plan(args.spec, args.out, flights=args.flights, resume=args.resume)
    check_output_dir(out, "--out")
    return fly_sweep(spec, out, workers=args.workers or _usable_cores(), scheduler=args.scheduler,
                     resume=args.resume, threshold=args.threshold, plots=not args.no_plots,
                     as_json=args.json, stop=stop, notes=notes)


def plan(spec_arg, out_arg, *, flights: int | None, resume: bool):
    """(spec, OUT, notes): the sweep to fly, with the flight count to reach. A resume takes the
    spec and the count from OUT (spec.json), so that it finishes the sweep that was started;
    `flights` only ever extends it."""
    from quadlink.base.config import ConfigError
    from quadlink.sweep import storage
    from quadlink.sweep.spec import MAX_FLIGHTS, load_spec
    if spec_arg is None and not (resume and out_arg):
        raise ConfigError("give a sweep SPEC (a name in configs/sweeps or a .toml path), "
                          "--resume --out DIR to complete a sweep, or --replay DIR ID")
    out = Path(out_arg) if out_arg else Path("runs") / f"sweep-{load_spec(spec_arg).name}"
    if not resume or not (out / "spec.json").exists():
        if spec_arg is None:
            raise ConfigError(f"--resume --out {out}: holds no sweep to complete (no spec.json); "
                              f"give a SPEC to start one there")
        return load_spec(spec_arg, flights=flights), out, []  # a new sweep
    stored = storage.load_stored_spec(out)
    n, notes = stored.flights, []
    if flights is not None and flights < n:
        raise ConfigError(f"--flights {flights}: the sweep in {out} has {n} flights, and --resume "
                          f"never shrinks a sweep; drop --flights to complete those {n}, or give "
                          f"more than {n} to extend it")
    if flights is not None and flights > n:
        if flights > MAX_FLIGHTS:
            raise ConfigError(f"--flights: the number of flights must be in [1, {MAX_FLIGHTS}], got {flights}")
        notes.append(f"extending the sweep in {out} from {n} to {flights} flights "
                     f"(flights 0-{n - 1} stay as they are)")
        n = flights
    if spec_arg is None:
        return dataclasses.replace(stored, flights=n), out, notes
    spec = load_spec(spec_arg)  # its hash is checked against OUT's before anything is read
    if spec.flights != n and flights is None:
        notes.append(f"the sweep in {out} has {n} flights ({spec.path} says {spec.flights}): "
                     f"completing those {n}; --flights N extends it")
    return dataclasses.replace(spec, flights=n), out, notes


def resume_hint(out: Path, flights: int) -> str:
    """The command that flies the rest of `flights` in OUT. OUT holds the spec and the flight
    count (--flights only when an extension was stopped before OUT recorded it)."""
    from quadlink.sweep import storage
    extend = storage.load_stored_spec(out).flights < flights
    return f"quadlink sweep --out {shlex.quote(str(out))} --resume" + (f" --flights {flights}" if extend else "")


def fly_sweep(spec, out: Path, *, workers: int, scheduler, resume: bool, threshold, plots: bool,
              as_json: bool, stop=None, notes=()) -> int:
    from quadlink.sweep import storage
    from quadlink.sweep.progress import Progress
    from quadlink.sweep.runner import ENGINE, Outcome, SweepError, run_sweep
    from quadlink.sweep.summary import summarize, text
    stop = stop if stop is not None else Interrupts()
    th = spec.success_steady_rms_m if threshold is None else threshold
    where = scheduler or f"{workers} local worker{'s' if workers != 1 else ''}"
    for note in notes:
        print(f"quadlink sweep: {note}", file=sys.stderr)
    print(f"quadlink sweep {spec.name}: {spec.flights} flights x {len(spec.controllers)} controllers "
          f"on {where} ({ENGINE} engine) -> {out}", file=sys.stderr, flush=True)
    bar = Progress(spec.flights, spec.controllers, th)
    outcome = None
    try:
        try:
            stop.live = True  # then the check: a signal just before is noted, one after raises
            if stop.requested:
                raise KeyboardInterrupt
            done0 = 0
            if resume and storage.check_sweep(out, spec, resume=True):  # the spec first: nothing read before
                prior = storage.read_rows(out, spec).to_pylist()
                bar.count(prior)
                done0 = len({r["flight_id"] for r in prior if r["flight_id"] < spec.flights})
                bar.done = bar.done0 = done0
            if done0 == spec.flights:
                print(f"quadlink sweep: nothing to do: {done0} of {spec.flights} flights are in {out}",
                      file=sys.stderr)
                outcome = Outcome(0, done0, False, 0.0)
            else:
                outcome = run_sweep(spec, out, workers=workers, scheduler=scheduler, resume=resume,
                                    progress=bar)
        finally:
            stop.live = False  # from here on a Ctrl-C is only noted: the summary is printed whole
    except KeyboardInterrupt:
        pass  # before the flights (or between them and here): the summary below says what is kept
    except SweepError as e:
        bar.close()
        print(f"quadlink sweep: error: {e}", file=sys.stderr)
        return 1
    bar.close()
    cut_short = stop.requested or (outcome is not None and outcome.interrupted)  # the flights
    if resume and outcome is not None and outcome.flown:
        print(f"resumed: {outcome.skipped} flights were done already, {outcome.flown} flown now",
              file=sys.stderr)
    if not (out / "spec.json").exists():  # stopped before OUT was made
        print("quadlink sweep: interrupted before the sweep started: nothing was flown or written",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    import pyarrow.compute as pc
    table = storage.read_rows(out, spec)
    table = table.filter(pc.less(table.column("flight_id"), spec.flights))
    summary = summarize(table, spec, th)
    summary.update(interrupted=cut_short, wall_s=outcome.wall_s if outcome else 0.0,
                   flown_now=outcome.flown if outcome else 0, engine=ENGINE, out=str(out))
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
    if stop.requested or cut_short:  # read last: a Ctrl-C during the summary counts too
        kept = summary["flights"]
        rest = (f"finish with: {resume_hint(out, spec.flights)}" if kept < spec.flights else
                "every flight had finished: nothing is left to fly")
        print(f"quadlink sweep: interrupted; {kept} of {spec.flights} flights are kept in {out}; {rest}",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    return 0


class Interrupts:
    """Ctrl-C and SIGTERM (a batch system's stop, as scancel sends) for one sweep command.

    While `live` (the sweep setting up and flying) the first one raises KeyboardInterrupt: it
    must wake the wait for results and stop the workers. Any later one, and any outside that
    phase (reading the arguments; the summary and figures), is only noted: a KeyboardInterrupt
    landing in the stopping or the summary would leave no summary and no resume hint. Writes
    of OUT hold a signal until they are whole (quadlink.sweep.storage)."""

    def __init__(self):
        self.requested = False
        self.live = False
        self._old = {}

    def __enter__(self):
        import threading
        if threading.current_thread() is not threading.main_thread():
            return self  # only the main thread may set handlers (and receives the signals)
        for s in (signal.SIGINT, signal.SIGTERM):
            if signal.getsignal(s) == signal.SIG_IGN:
                continue  # a background job's Ctrl-C is not meant for it
            self._old[s] = signal.signal(s, self._on_signal)
        return self

    def __exit__(self, *exc):
        for s, h in self._old.items():
            signal.signal(s, h)
        return False

    def _on_signal(self, signum, frame):
        first = not self.requested
        self.requested = True
        if first and self.live:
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
