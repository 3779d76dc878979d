"""Re-fly one flight of a finished sweep offline, with its logs, and check it against its rows.

The replay builds the flight from the stored spec exactly as the sweep did (same sampled
values, same seeds), so its row equals the stored one field for field; if it does not, the
configs or the engine changed since, and the differing columns are named.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from quadlink.base.config import ConfigError

from . import storage
from .flights import fly, row_from


@dataclass
class Replayed:
    controller: str
    stored: dict | None  # the dataset's row (None: the sweep never flew this flight)
    row: dict  # the replay's row
    result: object  # SimResult: metrics and log

    @property
    def differs(self) -> list[str]:
        if self.stored is None:
            return []
        return [k for k, v in self.row.items() if not same(v, self.stored.get(k))]


def same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def stored_rows(out: Path, flight_id: int) -> dict[str, dict]:
    import pyarrow.compute as pc
    import pyarrow.parquet as pq
    for p in storage.part_files(out):
        t = pq.read_table(p)
        hit = t.filter(pc.equal(t.column("flight_id"), flight_id))
        if hit.num_rows:
            return {r["controller"]: r for r in hit.to_pylist()}
    return {}


def replay(out: Path | str, flight_id: int, controllers=None) -> list[Replayed]:
    out = Path(out)
    spec = storage.load_stored_spec(out)
    if not 0 <= flight_id < spec.flights:
        raise ConfigError(f"--replay {out} {flight_id}: flight ids of this sweep are 0 to {spec.flights - 1}")
    names = list(controllers or spec.controllers)
    for c in names:
        if c not in spec.controllers:
            raise ConfigError(f"--controller {c}: not flown in this sweep; its controllers: {', '.join(spec.controllers)}")
    rows = stored_rows(out, flight_id)
    done = []
    for c in names:
        flight, res = fly(spec, flight_id, c)
        done.append(Replayed(c, rows.get(c), row_from(spec, flight, c, res), res))
    return done
