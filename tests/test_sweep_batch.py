"""A sweep flies each task's flights as one batch (quadlink/offline/batch.py): every row equals
the row of the same flight flown alone (fly_one, through simulate and numpy's metrics) field
for field, for every law, on 200 sampled vehicles of the bundled study's space (short flights),
including the ones that diverge or crash; and the compiled sums are numpy's."""
from __future__ import annotations

import math

import numpy as np
import pytest

import controllers

from quadlink.offline.metrics_kernel import pairwise_sum
from quadlink.sweep import runner, storage
from quadlink.sweep.spec import load_spec

from test_sweep_support import REPO, same_rows

VEHICLES = 200


def short_robustness(tmp_path, flights: int) -> object:
    """configs/sweeps/robustness_narrow.toml (every law, every quantity) with 2 s flights, and
    a delay that makes one flight in three leave the track or crash."""
    text = (REPO / "configs" / "sweeps" / "robustness_narrow.toml").read_text()
    head, vary = text.split("[vary]", 1)
    head = head.replace("seed = 2026", "seed = 2026\nduration_s = 2.0\nsteady_from_s = 1.0")
    old = 'control_delay_s = { dist = "uniform", low = 0.0, high = 0.01 }'
    assert old in vary
    vary = vary.replace(old, 'control_delay_s = { dist = "choice", values = [0.0, 0.006, 0.3] }')
    path = tmp_path / "short.toml"
    path.write_text(head + "[vary]" + vary)
    return load_spec(path, flights=flights)


def test_batched_rows_equal_flights_flown_alone_for_every_law(tmp_path, monkeypatch):
    from quadlink.sweep import flights
    spec = short_robustness(tmp_path, VEHICLES)
    assert set(spec.controllers) == set(controllers.NAMES)
    ids = tuple(range(VEHICLES))
    alone_in_task = []  # fly_task falls back to fly_one when the batch raises: not here
    real_one = flights.fly_one
    monkeypatch.setattr(flights, "fly_one", lambda *a: alone_in_task.append(a) or real_one(*a))
    batched = runner.fly_task(spec, ids)
    assert alone_in_task == []
    monkeypatch.setattr(flights, "fly_one", real_one)
    alone = [runner.fly_one(spec, i, c) for i in ids for c in spec.controllers]
    assert [(r["flight_id"], r["controller"]) for r in batched] == \
        [(r["flight_id"], r["controller"]) for r in alone]
    assert set(batched[0]) == set(storage.schema(spec).names)
    assert same_rows(batched, alone)
    # the space's corners are in it: flights that left the track, and estimates of the adaptive laws
    assert sum(r["diverged"] for r in batched) > 0 and sum(r["crashed"] for r in batched) > 0
    assert any(not math.isnan(r["rho_x"]) for r in batched if r["controller"] == "absmc-ext")


def test_a_flight_the_batch_cannot_take_is_flown_alone(tmp_path, monkeypatch):
    from quadlink.offline import batch
    spec = short_robustness(tmp_path, 3)
    real = batch.vehicle_flight

    def refuse_one(scn, ctrl, x0=None):
        if scn.name.endswith("#1"):
            raise batch.CannotBatch("not this one")
        return real(scn, ctrl, x0)

    monkeypatch.setattr(batch, "vehicle_flight", refuse_one)
    got = runner.fly_task(spec, (0, 1, 2))
    assert same_rows(got, [runner.fly_one(spec, i, c) for i in (0, 1, 2) for c in spec.controllers])


def test_the_flying_path_names_the_estimate_columns_as_the_dataset_does():
    from quadlink.sweep import flights
    assert flights.AXES == storage.AXES


@pytest.mark.parametrize("n", [0, 1, 7, 8, 9, 127, 128, 129, 256, 1000, 4097, 30001])
def test_compiled_sums_are_numpys(n):
    a = np.random.default_rng(n).standard_normal(n) * 10.0 ** np.random.default_rng(n + 1).uniform(-5, 5, n)
    assert pairwise_sum(a, 0, n) == np.sum(a)
