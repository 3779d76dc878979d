"""What a flight leaves behind in its log directory.

- `flight.csv`: one row per control tick while the trajectory is flown. The first columns are
  exactly quadlink.offline.simulate.LOG_FIELDS (so `quadlink plot` and quadlink.offline.plots draw a MAVLink
  flight and an offline run the same way); the extra columns are what only a MAVLink flight
  has: the setpoint as sent, the telemetry age and loop lateness, stale/held flags, the
  autopilot's own velocity estimate (`vx_est`...: `vx` is what the law was given, which
  `--velocity-from-position` blends), the
  autopilot's boot-clock stamps of the row's attitude (`t_vehicle_s`) and position estimate
  (`t_position_s`: what `quadlink score` aligns a truth log by), how long before the tick
  the estimate was taken (`ref_age_s`: `x_ref`... are the reference at `t - ref_age_s`, the
  estimate's instant, so that a row's error is the estimate's), and last the simulator's
  ground truth at the estimate's instant (truth_x/y/z, NWU in the estimate's
  frame; NaN without one: quadlink.companion.truth).
  Time `t` is trajectory time: 0 when offboard control began (the anchor instant).
- `flight.tlog`: every MAVLink frame in both directions, each preceded by its arrival or
  departure time as an 8-byte big-endian count of microseconds since the Unix epoch: the
  format QGroundControl writes and pymavlink's `mavlogdump.py` reads.
- `metrics.json`: the metrics object printed at the end (same keys as `quadlink simulate`).
- `events.log`: the mission's notices, one per line, stamped with companion time.
"""
from __future__ import annotations

import csv
import json
import math
import struct
from pathlib import Path

import numpy as np

CSV_NAME = "flight.csv"
TLOG_NAME = "flight.tlog"
METRICS_NAME = "metrics.json"
EVENTS_NAME = "events.log"

# Matches quadlink.offline.simulate.LOG_FIELDS (kept literal so the companion can write a log with
# no dependency on the offline simulator; a test checks the two stay equal).
SIM_FIELDS = ("t", "x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi",
              "phi_dot", "theta_dot", "psi_dot",
              "x_ref", "y_ref", "z_ref", "yaw_ref", "err_m",
              "thrust_n", "mx_nm", "my_nm", "mz_nm",
              "phi_d", "theta_d", "psi_d", "p_d", "q_d", "r_d",
              "c1_x", "c1_y", "c1_z", "c1_phi", "c1_theta", "c1_psi",
              "rho_x", "rho_y", "rho_z", "rho_phi", "rho_theta", "rho_psi", "saturated",
              "bias_x", "bias_y", "bias_z", "bias_phi", "bias_theta", "bias_psi")
EXTRA_FIELDS = ("t_companion_s", "t_vehicle_s", "vx_ref", "vy_ref", "vz_ref",
                "ex_m", "ey_m", "ez_m",
                "s_x", "s_y", "s_z", "s_phi", "s_theta", "s_psi",
                "sp_0", "sp_1", "sp_2", "sp_3", "sp_thrust",
                "telemetry_age_s", "late_s", "stale", "held",
                "trim_x", "trim_y", "trim_z", "vx_est", "vy_est", "vz_est", "t_position_s",
                "ref_age_s", "truth_x", "truth_y", "truth_z")
FIELDS = SIM_FIELDS + EXTRA_FIELDS


class TlogWriter:
    """Raw MAVLink frames with 8-byte big-endian microsecond timestamps.

    `deferred`: frames are kept in memory (up to `DEFERRED_MAX_BYTES`) until `open()`, so that
    a connection that never reaches an autopilot leaves no file or directory behind."""

    DEFERRED_MAX_BYTES = 4 << 20  # a few seconds of connect traffic is far less

    def __init__(self, path: Path | str, *, deferred: bool = False):
        self.path = Path(path)
        self._pack = struct.Struct(">Q").pack
        self._f = None
        self._early: bytearray | None = bytearray() if deferred else None
        if not deferred:
            self.open()

    def open(self) -> None:
        if self._f is not None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = self.path.open("wb", buffering=1 << 16)
        if self._early:
            self._f.write(self._early)
        self._early = None

    def write(self, frame: bytes, t_unix_s: float) -> None:
        if self._f is None:
            if len(self._early) < self.DEFERRED_MAX_BYTES:
                self._early += self._pack(int(t_unix_s * 1e6)) + frame
            return
        self._f.write(self._pack(int(t_unix_s * 1e6)))
        self._f.write(frame)

    def close(self) -> None:
        if self._f is not None and not self._f.closed:
            self._f.close()
        self._early = None


class FlightCsv:
    """The per-tick flight log. With a file, rows go straight to disk and nothing is kept in
    memory (a companion flies for as long as the battery lasts: at 250 Hz, keeping rows cost
    ~0.5 MB/s); `arrays()` reads the file back at the end. Without one (tests, embedding),
    rows are kept in memory."""

    def __init__(self, path: Path | str | None, *, deferred: bool = False):
        self.path = Path(path) if path is not None else None
        self._rows: list[tuple] | None = None
        self._n = 0
        self._f = None
        if self.path is None:
            self._rows = []
        elif not deferred:
            self.open()

    def open(self) -> None:
        """Create the file (and its directory) with the header; a deferred log waits for this."""
        if self._f is not None or self.path is None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = self.path.open("w", newline="")
        self._w = csv.writer(self._f)
        self._w.writerow(FIELDS)

    def __len__(self) -> int:
        return self._n

    def append(self, row: tuple) -> None:
        if len(row) != len(FIELDS):
            raise ValueError(f"flight log row has {len(row)} values, expected {len(FIELDS)}")
        self._n += 1
        if self._rows is not None:
            self._rows.append(row)
        else:
            self._w.writerow(row)  # repr of each float: exact, and formatted in C

    def arrays(self) -> dict:
        if self._rows is not None:
            arr = np.array(self._rows, dtype=float).reshape(-1, len(FIELDS))
            return {name: arr[:, i] for i, name in enumerate(FIELDS)}
        if self._f is not None and not self._f.closed:
            self._f.flush()
        return read_csv(self.path)

    def close(self) -> None:
        if self._f is not None and not self._f.closed:
            self._f.close()


def read_csv(path: Path | str) -> dict:
    """A flight CSV (or a `quadlink simulate --log` CSV) as {column: numpy array}."""
    path = Path(path)
    with path.open(newline="") as f:
        r = csv.reader(f)
        header = next(r, None)
        if not header:
            raise ValueError(f"{path}: empty log")
        rows = [[_float(v) for v in row] for row in r if row]
    arr = np.array(rows, dtype=float).reshape(-1, len(header))
    return {name: arr[:, i] for i, name in enumerate(header)}


def _float(v: str) -> float:
    try:
        return float(v)
    except ValueError:
        return math.nan


def write_json(path: Path | str, obj) -> None:
    Path(path).write_text(json.dumps(obj, indent=2) + "\n")
