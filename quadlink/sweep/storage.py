"""A sweep's output directory: the spec, its hash, and the results as a Parquet dataset.

    OUT/spec.toml        the spec file as given (for people)
    OUT/spec.json        the spec as parsed, with the base scenario resolved (replay reads it)
    OUT/spec.sha256      hash of everything that decides a row (SweepSpec.digest)
    OUT/flights/part-<first flight>-<last flight>.parquet   one file per finished task

Each part is written to a temporary name and renamed into place, so a sweep killed at any
moment (SIGKILL included) leaves only whole parts; a left-over temporary is deleted on resume.
The dataset reads as one table: `pandas.read_parquet(OUT / "flights")`,
`polars.read_parquet(OUT / "flights" / "*.parquet")`, `pyarrow.parquet.read_table(...)`.
"""
from __future__ import annotations

import contextlib
import fcntl
import json
import os
import shutil
import signal
import threading
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from quadlink.base.config import ConfigError

from .spec import SweepSpec

PARTS = "flights"
TMP_PREFIX = ".tmp-"
AXES = ("x", "y", "z", "phi", "theta", "psi")

# Columns of every row beside the sampled values, in order. A metric the flight could not
# give (no steady window after an early crash, no adaptive estimate) is NaN.
ID_COLUMNS = (("flight_id", pa.int64()), ("controller", pa.string()),
              ("sweep_seed", pa.int64()), ("flight_seed", pa.int64()))
METRIC_COLUMNS = (
    ("steady_rms_error_m", pa.float64()), ("steady_max_error_m", pa.float64()),
    ("rms_error_m", pa.float64()), ("diverged", pa.bool_()), ("crashed", pa.bool_()),
    ("crash", pa.string()), ("error", pa.string()), ("saturation_fraction", pa.float64()),
    ("chattering", pa.float64()), ("effort", pa.float64()), ("thrust_rms_n", pa.float64()),
    ("flown_s", pa.float64()),
    *((f"c1_hat_{a}", pa.float64()) for a in AXES),
    *((f"rho_{a}", pa.float64()) for a in AXES))


def schema(spec: SweepSpec) -> pa.Schema:
    return pa.schema([*ID_COLUMNS, *((c, pa.float64()) for c in spec.columns), *METRIC_COLUMNS])


def parts_dir(out: Path) -> Path:
    return Path(out) / PARTS


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(TMP_PREFIX + path.name)
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _spec_difference(stored: dict, spec: SweepSpec) -> str:
    new = spec.to_json()
    diff = [k for k in ("base_scenario", "controllers", "seed", "duration_s", "steady_from_s", "vary")
            if stored.get(k) != new.get(k)]
    if diff:
        return "these differ: " + ", ".join(f"{k} ({stored.get(k)!r} then, {new.get(k)!r} now)"
                                            if k != "vary" else "vary" for k in diff)
    return ("the spec reads the same, but the base scenario, configs/vehicle.toml, "
            "configs/controllers.toml or the offline engine changed since")


@contextlib.contextmanager
def _whole():
    """A Ctrl-C or SIGTERM while OUT is made or a part is written lands when the write is whole:
    a half-written part is a finished task lost, a half-made OUT a sweep that cannot be resumed.
    A held signal goes to the handler that was there before, right after the write."""
    if threading.current_thread() is not threading.main_thread():
        yield  # signals run in the main thread only: this write cannot be interrupted by one
        return
    held: list[int] = []
    old = {}
    try:
        for s in (signal.SIGINT, signal.SIGTERM):
            h = signal.getsignal(s)
            if h is None or h == signal.SIG_IGN:
                continue  # ignored (a background job's Ctrl-C), or not Python's to restore
            old[s] = h
            signal.signal(s, lambda signum, frame: held.append(signum))
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        for s in dict.fromkeys(held):
            if callable(old[s]):
                old[s](s, None)
            else:
                signal.raise_signal(s)  # SIG_DFL: as if it came now


class SweepLock:
    """Held while a sweep writes into OUT: two sweeps in one directory would fly the same
    flights twice. A POSIX record lock, so the kernel drops it when the process dies (SIGKILL
    included) and forked workers do not inherit it."""

    NAME = ".lock"

    def __init__(self, out: Path):
        self.file = open(Path(out) / self.NAME, "a+")
        try:
            fcntl.lockf(self.file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self.file.seek(0)
            holder = self.file.read().strip() or "?"
            self.file.close()
            raise ConfigError(f"--out {out}: another quadlink sweep (pid {holder}) is writing there; "
                              f"wait for it to finish or stop it first") from None
        self.file.truncate(0)
        self.file.write(f"{os.getpid()}\n")
        self.file.flush()

    def close(self) -> None:
        self.file.close()


def check_sweep(out: Path, spec: SweepSpec, *, resume: bool) -> bool:
    """Whether OUT holds this very sweep (True) or nothing yet (False); an error for anything
    else. Changes nothing."""
    out = Path(out)
    digest_file = out / "spec.sha256"
    if digest_file.exists():
        if not resume:
            raise ConfigError(f"--out {out}: holds a sweep already; pass --resume to complete it, "
                              f"or give another --out")
        stored = digest_file.read_text().strip()
        if stored != spec.digest():
            try:
                was = json.loads((out / "spec.json").read_text())
            except (OSError, ValueError):
                was = {}
            raise ConfigError(f"--resume {out}: that sweep was made from another spec "
                              f"({stored[:12]} there, {spec.digest()[:12]} now); "
                              f"{_spec_difference(was, spec)}. Resume with the spec it was made "
                              f"from, or give another --out")
        return True
    if out.exists() and any(out.iterdir()):
        raise ConfigError(f"--out {out}: exists, is not empty and holds no sweep (no spec.sha256); "
                          f"give a new or empty directory")
    return False


def open_sweep(out: Path, spec: SweepSpec, *, resume: bool) -> SweepLock:
    """Create OUT for `spec`, or check that it holds this very sweep when resuming; the lock
    returned is held until closed."""
    out = Path(out)
    resuming = check_sweep(out, spec, resume=resume)
    with _whole():
        if resuming:
            lock = SweepLock(out)
            for p in parts_dir(out).glob(TMP_PREFIX + "*"):
                p.unlink()  # a part being written when the sweep was killed
            # the flight count to reach (an extension's), read by the next --resume
            _write_atomic(out / "spec.json", json.dumps(spec.to_json(), indent=1).encode())
            return lock
        parts_dir(out).mkdir(parents=True, exist_ok=True)
        lock = SweepLock(out)
        if spec.path is not None:
            shutil.copyfile(spec.path, out / "spec.toml")
        _write_atomic(out / "spec.json", json.dumps(spec.to_json(), indent=1).encode())
        _write_atomic(out / "spec.sha256", (spec.digest() + "\n").encode())
        _fsync_dir(out)
        return lock


def load_stored_spec(out: Path) -> SweepSpec:
    out = Path(out)
    try:
        return SweepSpec.from_json(json.loads((out / "spec.json").read_text()))
    except FileNotFoundError:
        raise ConfigError(f"{out}: not a sweep directory (no spec.json); give the --out of a sweep") from None
    except (ValueError, KeyError, TypeError) as e:
        raise ConfigError(f"{out / 'spec.json'}: unreadable ({e}); the sweep directory is damaged") from None


def part_name(flight_ids) -> str:
    return f"part-{min(flight_ids):07d}-{max(flight_ids):07d}.parquet"


def write_part(out: Path, spec: SweepSpec, flight_ids, rows: list[dict]) -> Path:
    table = pa.Table.from_pylist(rows, schema=schema(spec))
    path = parts_dir(out) / part_name(flight_ids)
    tmp = path.with_name(TMP_PREFIX + path.name)
    with _whole():
        pq.write_table(table, tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
        _fsync_dir(path.parent)  # the rename itself survives a power cut too
    return path


def part_files(out: Path) -> list[Path]:
    return sorted(p for p in parts_dir(out).glob("part-*.parquet"))


def done_flights(out: Path) -> set[int]:
    """Flight ids of every finished part (a flight's rows, all controllers, share a part)."""
    done: set[int] = set()
    for p in part_files(out):
        try:
            ids = pq.read_table(p, columns=["flight_id"]).column("flight_id").to_pylist()
        except (OSError, pa.ArrowInvalid) as e:
            raise ConfigError(f"{p}: unreadable part ({e}); delete it and --resume to fly its "
                              f"flights again") from None
        done.update(ids)
    return done


def read_rows(out: Path, spec: SweepSpec | None = None) -> pa.Table:
    """All finished rows, sorted by flight and controller order."""
    files = part_files(out)
    spec = spec or load_stored_spec(out)
    if not files:
        return schema(spec).empty_table()
    table = pa.concat_tables([pq.read_table(p) for p in files])
    order = {c: i for i, c in enumerate(spec.controllers)}
    rank = pa.array([order.get(c, len(order)) for c in table.column("controller").to_pylist()])
    table = table.append_column("_rank", rank)
    table = table.sort_by([("flight_id", "ascending"), ("_rank", "ascending")])
    return table.drop_columns(["_rank"])
