"""`quadlink plot LOG_DIR`: the figures of `compare` from a flight's log directory (or CSV).

A `quadlink fly` log directory holds flight.csv (its first columns are the offline simulation's
LOG_FIELDS) and metrics.json (for the true drag targets); `quadlink simulate --log FILE.csv`
CSVs work too. Several logs are drawn on the same axes, labelled by directory name.
"""
from __future__ import annotations

import json
from pathlib import Path

from quadlink.companion.flightlog import CSV_NAME, METRICS_NAME, read_csv


def add_parser(sub):
    p = sub.add_parser("plot", help="draw the figures of a flight log directory",
                       description="Draw path_3d.png, error.png, commands.png and estimates.png "
                                   "(the figures of `compare`) from `quadlink fly` log directories "
                                   "or `quadlink simulate --log` CSV files.")
    p.add_argument("logs", nargs="+", metavar="LOG_DIR", help="a fly log directory or a CSV file (several: overlaid)")
    p.add_argument("--out", default=None, metavar="DIR", help="where to write (default LOG_DIR/figures)")
    p.add_argument("--title", default=None, help="figure title (default: the controller and scenario)")
    p.set_defaults(func=run)


def _load(path: Path):
    from quadlink.base.config import ConfigError
    csv_path = path / CSV_NAME if path.is_dir() else path
    if not csv_path.exists():
        raise ConfigError(f"{path}: no {CSV_NAME} here (is it a `quadlink fly` log directory?)")
    try:
        log = read_csv(csv_path)
    except (ValueError, OSError) as e:
        raise ConfigError(f"{csv_path}: cannot read the log: {e}") from None
    missing = [k for k in ("t", "x", "y", "z", "x_ref", "y_ref", "z_ref", "err_m") if k not in log]
    if missing:
        raise ConfigError(f"{csv_path}: not a flight log (missing columns {', '.join(missing)})")
    if len(log["t"]) < 2:
        raise ConfigError(f"{csv_path}: the log has fewer than two rows: nothing was flown in offboard")
    meta = {}
    mpath = (path if path.is_dir() else path.parent) / METRICS_NAME
    if mpath.exists():
        try:
            meta = json.loads(mpath.read_text())
        except ValueError:
            meta = {}
    return log, meta


def plot_dir(*paths, out=None, title=None) -> list[Path]:
    """Draw the figure set for one or more logs; returns the files written."""
    from quadlink.offline.plots import figure_set, plot_targets
    paths = [Path(p) for p in paths]
    logs, metas = {}, []
    for p in paths:
        log, meta = _load(p)
        label = meta.get("controller") or p.stem
        if label in logs:
            label = f"{label} ({p.name})"
        logs[label] = log
        metas.append(meta)
    first = paths[0]
    out = Path(out) if out else (first if first.is_dir() else first.parent) / "figures"
    m0 = metas[0]
    if title is None:
        title = m0.get("scenario", "") if m0 else ""
        fl = m0.get("flight", {}) if m0 else {}
        if fl:
            title = f"{title} ({fl.get('setpoint')} setpoints, {fl.get('rate_hz', 0):g} Hz, MAVLink)"
    setpoint = (m0.get("flight") or {}).get("setpoint") if m0 else None
    return figure_set(logs, out, title=title, targets=plot_targets(*metas), setpoint=setpoint)


def run(args) -> int:
    figs = plot_dir(*args.logs, out=args.out, title=args.title)
    for f in figs:
        print(f)
    return 0
