"""Every registered law flies every bundled scenario as recorded (tests/law_flights.py says what
is recorded and when re-recording is legitimate).

Tolerance 1e-9: relative per value for the final log row and the metrics; for the time series
relative to the largest value of that series in the flight (a position that passes through zero
is compared at the scale of its flight, not of its zero crossing). In practice the flights are
bit for bit."""
from __future__ import annotations

import numpy as np
import pytest

import controllers
from quadlink.offline.scenarios import load_scenario, scenario_names

import law_flights as LF

REL = 1e-9


@pytest.fixture(scope="module")
def recorded():
    with np.load(LF.FIXTURE) as z:
        return {k: z[k] for k in z.files}


def test_the_fixture_covers_every_law_and_scenario(recorded):
    want = {f"{LF.key(law, s)}:{p}" for law in controllers.NAMES for s in scenario_names()
            for p in ("series", "last", "metrics")}
    assert set(recorded) == want, "re-record with python -m tests.law_flights (see its docstring)"


@pytest.mark.parametrize("scenario", scenario_names())
def test_every_law_flies_the_recorded_flight(recorded, scenario):
    scn = load_scenario(scenario)
    for law in controllers.NAMES:
        got = LF.summary(law, scn)
        where = LF.key(law, scenario)
        want = recorded[f"{where}:series"]
        assert got["series"].shape == want.shape, where
        scale = np.nanmax(np.abs(want), axis=1, keepdims=True)
        for i, name in enumerate(LF.SERIES):
            np.testing.assert_allclose(got["series"][i], want[i], rtol=0.0,
                                       atol=REL * max(scale[i, 0], 1e-300), equal_nan=True,
                                       err_msg=f"{where}: {name}")
        for part in ("last", "metrics"):
            np.testing.assert_allclose(got[part], recorded[f"{where}:{part}"], rtol=REL,
                                       atol=1e-300, equal_nan=True, err_msg=f"{where}: {part}")
