"""The same sweep on a real Dask cluster (a LocalCluster: scheduler and two worker processes
over TCP on 127.0.0.1) through `quadlink sweep --scheduler` gives the local run's rows."""
from __future__ import annotations

import pytest

from quadlink.sweep.runner import run_sweep
from quadlink.sweep.spec import load_spec

from test_sweep_support import quadlink, rows, same_rows, write_spec

distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", protocol="tcp", scheduler_port=0,
                                  dashboard_address=None) as c:
        yield c


def test_a_sweep_on_a_dask_cluster_gives_the_local_rows(cluster, tmp_path):
    path = write_spec(tmp_path, flights=5)
    address = cluster.scheduler_address
    assert address.startswith("tcp://127.0.0.1:")
    r = quadlink("sweep", path, "--out", tmp_path / "dask", "--scheduler", address, "--no-plots", timeout=180)
    assert r.returncode == 0, r.stderr
    assert f"on {address}" in r.stderr
    run_sweep(load_spec(path), tmp_path / "local", workers=1)
    on_dask = rows(tmp_path / "dask")
    assert len(on_dask) == 10
    assert same_rows(on_dask, rows(tmp_path / "local"))
    # the flights were tasks of this cluster's scheduler (keys sweep-<hash>-<first>-<last>)
    assert "sweep" in cluster.scheduler.task_prefixes
    assert len(cluster.scheduler.workers) == 2


def test_a_bad_scheduler_address_is_a_usage_error(tmp_path):
    r = quadlink("sweep", write_spec(tmp_path), "--scheduler", "127.0.0.1:8786", "--out", tmp_path / "o")
    assert r.returncode == 2 and "expected a Dask scheduler address like tcp://HOST:8786" in r.stderr
