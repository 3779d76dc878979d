"""A flight's rows matched to a truth log by the autopilot's boot clock.

Each flight.csv row keeps the boot-clock stamp of its position estimate (`t_position_s`:
LOCAL_POSITION_NED's time_boot_ms; older logs only `t_vehicle_s`, ATTITUDE's, said so). That
stamp is truncated to the millisecond, so it names an instant in [t, t + 1 ms): the truth is
interpolated at its middle, linearly between the log's samples and never across a gap longer
than GAP_MAX_S. The truth is then put in the estimate's frame: shifted by where its origin
sits from the estimate's origin, both from the log (`origin_offset_m`, NWU); with no origins
in the log, by the mean difference over the flight (a constant estimate bias goes with it:
said in `offset_from`)."""
from __future__ import annotations

import numpy as np

from quadlink.base import frames
from quadlink.truth.metrics import truth_figures
from quadlink.truth.track import TruthLogError, TruthTrack

STAMP_S = 0.001     # time_boot_ms is truncated to the millisecond
GAP_MAX_S = 0.5     # never interpolated across a longer gap in the truth
STAMP_COLUMNS = ("t_position_s", "t_vehicle_s")  # best first
NED_TO_NWU = np.array([1.0, -1.0, -1.0])


def stamps_of(log: dict, where: str) -> tuple[np.ndarray, str]:
    """The rows' boot-clock stamps [s] and the column they came from."""
    for col in STAMP_COLUMNS:
        if col in log and np.isfinite(log[col]).any():
            return np.asarray(log[col], dtype=float), col
    raise TruthLogError(f"{where}: the flight log has no autopilot boot-clock stamps "
                        f"({' or '.join(STAMP_COLUMNS)}): it is not a `quadlink fly` log")


def truth_at(track: TruthTrack, stamps_s) -> np.ndarray:
    """(n, 3) true NED position [m] from the truth's origin at each stamp; NaN outside the
    log or across a gap."""
    target = np.asarray(stamps_s, dtype=float) + 0.5 * STAMP_S
    ts, p = track.t_s, track.pos_ned_m
    i = np.clip(np.searchsorted(ts, target, side="right"), 1, len(ts) - 1)
    t0, t1 = ts[i - 1], ts[i]
    f = ((target - t0) / (t1 - t0))[:, None]
    out = p[i - 1] + f * (p[i] - p[i - 1])
    bad = ~np.isfinite(target) | (target < ts[0]) | (target > ts[-1]) | (t1 - t0 > GAP_MAX_S)
    out[bad] = np.nan
    return out


def score(log: dict, track: TruthTrack, steady_from_s: float, where: str = "flight") -> dict:
    """The truth-scored figures of a flight log against a truth track, and how they were had."""
    stamps, col = stamps_of(log, where)
    rows = np.isfinite(stamps)
    tru_ned = truth_at(track, stamps)
    have = np.all(np.isfinite(tru_ned), axis=1)
    if not have.any():
        span = (np.nanmin(stamps), np.nanmax(stamps))
        raise TruthLogError(
            f"no time overlap: the flight's rows span {span[0]:.3f}-{span[1]:.3f} s of the "
            f"autopilot's boot clock, {track.path}'s truth {track.t_s[0]:.3f}-{track.t_s[-1]:.3f} s: "
            f"give the log the autopilot wrote during this flight (a restart starts a new log)")
    est = np.column_stack([log["x"], log["y"], log["z"]]).astype(float)
    ref = np.column_stack([log["x_ref"], log["y_ref"], log["z_ref"]]).astype(float)
    notes = []
    if col != STAMP_COLUMNS[0]:
        notes.append(f"rows stamped by {col} (a log from before {STAMP_COLUMNS[0]} was kept): "
                     f"the attitude's stamp, not the position estimate's")
    first = float(stamps[rows][0])
    est_origin = track.estimate_origin_at(first)
    if track.truth_origin is not None and est_origin is not None:
        offset_ned = np.asarray(frames.global_to_ned(*track.truth_origin, est_origin))
        offset_from = "origins in the log"
        moved = [ts for ts, _ in track.estimate_origins if first < ts <= float(stamps[rows][-1])]
        if moved:
            notes.append(f"the estimate's origin moved during the flight (at {moved[0]:.3f} s): "
                         f"the offset is the one at the first row")
    else:
        nwu_diff = est[have] - tru_ned[have] * NED_TO_NWU
        offset_ned = nwu_diff.mean(axis=0) * NED_TO_NWU
        offset_from = "mean difference over the flight (the log holds no origins: a constant estimate bias is removed with it)"
        notes.append(f"offset: {offset_from}")
    tru = (tru_ned + offset_ned) * NED_TO_NWU
    figures = truth_figures(log["t"], est, ref, tru, steady_from_s)
    t0_boot = float(np.median(stamps[rows] + 0.5 * STAMP_S - np.asarray(log["t"], dtype=float)[rows]))
    dt = np.diff(track.t_s)
    report = {
        "source": track.source, "log": track.path, "autopilot": track.autopilot,
        "stamp_column": col, "rows": int(rows.sum()), "rows_with_truth": int(have.sum()),
        "trajectory_t0_boot_s": t0_boot,
        "flight_boot_s": [first, float(stamps[rows][-1])],
        "truth_boot_s": [float(track.t_s[0]), float(track.t_s[-1])],
        "truth_rate_hz": float(1.0 / np.median(dt)),
        "origin_offset_m": [float(v) + 0.0 for v in offset_ned * NED_TO_NWU],
        "offset_from": offset_from, "notes": notes,
    }
    if all(k in log for k in ("truth_x", "truth_y", "truth_z")):
        live = np.column_stack([log["truth_x"], log["truth_y"], log["truth_z"]]).astype(float)
        both = have & np.all(np.isfinite(live), axis=1)
        if both.sum() >= 2:
            d = np.linalg.norm(live[both] - tru[both], axis=1)
            report["log_vs_stream_rms_m"] = float(np.sqrt(np.mean(d ** 2)))
    return {**figures, "truth_origin_offset_m": report["origin_offset_m"], "truth_log": report}
