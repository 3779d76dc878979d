"""`quadlink score FLIGHT_DIR --truth LOG`: a `quadlink fly` flight scored against the
simulator's ground truth as the autopilot logged it (PX4 .ulg, ArduPilot .BIN), aligned by the
autopilot's boot clock (quadlink.truth). Writes FLIGHT_DIR/score.json and prints the figures
beside the flight's own (on its estimate)."""
from __future__ import annotations

import json
from pathlib import Path

from quadlink.base.config import ConfigError
from quadlink.companion.flightlog import CSV_NAME, METRICS_NAME, read_csv, write_json

SCORE_NAME = "score.json"
STEADY_DEFAULT_S = 10.0
FLIGHT_KEYS = ("controller", "scenario", "steady_from_s", "steady_rms_error_m", "steady_max_error_m",
               "rms_error_m", "diverged")


def add_parser(sub):
    p = sub.add_parser("score", help="score a flight against the simulator's truth in the autopilot's log",
                       description="Score a `quadlink fly` flight against the simulator's ground truth "
                                   "from the autopilot's own log: PX4 .ulg "
                                   "(vehicle_local_position_groundtruth) or ArduPilot SITL .BIN (SIM2), "
                                   "aligned by the autopilot's boot clock, the offset between the "
                                   "estimate's origin and the truth's removed. Writes FLIGHT_DIR/score.json.")
    p.add_argument("flight", metavar="FLIGHT_DIR", help="a `quadlink fly` log directory")
    p.add_argument("--truth", required=True, metavar="LOG", help="the autopilot's log of that flight (.ulg or .BIN)")
    p.add_argument("--steady-from", type=float, default=None, metavar="S",
                   help="start of the steady window [s of trajectory time] (default: the flight's, "
                        "from its metrics.json)")
    p.add_argument("--json", action="store_true", help="print score.json instead of the summary")
    p.set_defaults(func=run)


def load_flight(path: Path) -> tuple[dict, dict]:
    csv_path = path / CSV_NAME
    if not path.is_dir() or not csv_path.exists():
        raise ConfigError(f"{path}: no {CSV_NAME} here: give the log directory a `quadlink fly` "
                          f"wrote (quadlink-logs/fly-DATE-TIME)")
    try:
        log = read_csv(csv_path)
    except (ValueError, OSError) as e:
        raise ConfigError(f"{csv_path}: cannot read the flight log ({e}): give a whole flight.csv") from None
    missing = [k for k in ("t", "x", "y", "z", "x_ref", "y_ref", "z_ref") if k not in log]
    if missing:
        raise ConfigError(f"{csv_path}: not a flight log (no {', '.join(missing)}): give a "
                          f"`quadlink fly` log directory")
    if len(log["t"]) < 2:
        raise ConfigError(f"{csv_path}: fewer than two rows: nothing was flown in offboard to score")
    meta = {}
    mpath = path / METRICS_NAME
    if mpath.exists():
        try:
            meta = json.loads(mpath.read_text())
        except ValueError as e:
            raise ConfigError(f"{mpath}: not JSON ({e}): remove it, or give --steady-from") from None
    return log, meta


def score_dir(flight: Path | str, truth: Path | str, steady_from_s: float | None = None) -> dict:
    """The score object written to FLIGHT_DIR/score.json."""
    from quadlink.truth.align import score
    from quadlink.truth.read import read_truth
    flight = Path(flight)
    log, meta = load_flight(flight)
    track = read_truth(truth)
    steady = steady_from_s if steady_from_s is not None else meta.get("steady_from_s", STEADY_DEFAULT_S)
    out = {k: meta.get(k) for k in FLIGHT_KEYS if k in meta}
    out["steady_from_s"] = steady
    out.update(score(log, track, steady, where=str(flight / CSV_NAME)))
    if meta.get("truth_steady_rms_m") is not None:  # the live truth stream's, beside
        out["stream_truth_steady_rms_m"] = meta["truth_steady_rms_m"]
    write_json(flight / SCORE_NAME, out)
    return out


def _mm(v) -> str:
    return "-" if v is None else f"{1000 * v:.1f} mm"


def run(args) -> int:
    out = score_dir(args.flight, args.truth, args.steady_from)
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    tl = out["truth_log"]
    off = ", ".join(f"{v:+.3f}" for v in tl["origin_offset_m"])
    print(f"truth: {tl['source']} ({tl['autopilot'] or 'autopilot not named'}), {tl['truth_rate_hz']:.0f} Hz, "
          f"{tl['rows_with_truth']} of {tl['rows']} rows aligned by {tl['stamp_column']}")
    print(f"trajectory t = 0 at {tl['trajectory_t0_boot_s']:.3f} s of the autopilot's boot clock; "
          f"origin offset removed: ({off}) m NWU, from {tl['offset_from']}")
    print(f"steady window t >= {out['steady_from_s']:g} s: on the estimate {_mm(out.get('steady_rms_error_m'))}, "
          f"on the truth {_mm(out['truth_steady_rms_m'])} (max {_mm(out['truth_steady_max_m'])}), "
          f"estimate vs truth {_mm(out['estimate_vs_truth_rms_m'])}")
    print(f"  horizontal alone: on the truth {_mm(out['truth_steady_rms_xy_m'])}, estimate vs truth "
          f"{_mm(out['estimate_vs_truth_rms_xy_m'])}")
    if "log_vs_stream_rms_m" in tl:
        print(f"the log's truth against the live stream's: {_mm(tl['log_vs_stream_rms_m'])} RMS")
    for n in tl["notes"]:
        print(f"note: {n}")
    print(f"wrote {Path(args.flight) / SCORE_NAME}")
    return 0
