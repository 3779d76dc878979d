"""`quadlink sweep` on local cores: one Parquet row per flight and controller, the same rows
whatever the number of workers, diverging flights as rows, replay equal to its row, resume
checks its spec, and a summary that counts what the rows say."""
from __future__ import annotations

import io
import json
import subprocess
import sys

import numpy as np
import pyarrow.parquet as pq
import pytest

from quadlink.base.config import ConfigError
from quadlink.sweep import flights, runner, storage
from quadlink.sweep.progress import Progress
from quadlink.sweep.replay import replay
from quadlink.sweep.runner import run_sweep
from quadlink.sweep.spec import load_spec
from quadlink.sweep.summary import summarize, text

from test_sweep_support import ENV, REPO, quadlink, quadlink_here, rows, same_rows, write_spec


@pytest.fixture(scope="module")
def cli_sweep(tmp_path_factory):
    """A 4-flight sweep run by the CLI on two worker processes."""
    tmp = tmp_path_factory.mktemp("cli")
    spec = write_spec(tmp, flights=4)
    out = tmp / "out"
    r = quadlink("sweep", spec, "--out", out, "--workers", 2, "--json")
    assert r.returncode == 0, r.stderr
    return spec, out, json.loads(r.stdout), r.stderr


def test_one_row_per_flight_and_controller_readable_by_pandas_and_polars(cli_sweep):
    spec_path, out, summary, stderr = cli_sweep
    spec = load_spec(spec_path)
    got = rows(out)
    assert [(r["flight_id"], r["controller"]) for r in got] == [
        (i, c) for i in range(4) for c in sorted(spec.controllers)]
    for r in got:
        assert r["sweep_seed"] == 7 and 0.8 <= r["mass_scale"] <= 1.2 and r["control_delay_s"] == 0.002
        assert r["steady_rms_error_m"] > 0 and r["flown_s"] == pytest.approx(3.0)
        assert 0.0 <= r["saturation_fraction"] <= 1.0 and r["error"] is None
        assert (r["rho_x"] == r["rho_x"]) == (r["controller"] == "absmc-ext")  # estimates of the adaptive law only
    pairs = {}
    for r in got:  # the paired comparison: both controllers flew the same vehicle
        pairs.setdefault(r["flight_id"], []).append({k: r[k] for k in spec.columns + ("flight_seed",)})
    assert all(a == b for a, b in pairs.values())
    pd = pytest.importorskip("pandas")
    pl = pytest.importorskip("polars")
    df = pd.read_parquet(out / "flights")
    assert len(df) == 8 and set(spec.columns) <= set(df.columns)
    assert pl.read_parquet(str(out / "flights" / "*.parquet")).shape == df.shape
    assert (out / "spec.toml").read_text() == spec_path.read_text()
    assert (out / "spec.sha256").read_text().strip() == spec.digest()
    assert "4/4 flights (100%)" in stderr and "ETA" in stderr and "bsc" in stderr
    assert json.loads((out / "summary.json").read_text())["controllers"] == summary["controllers"]
    assert (out / "cdf.png").stat().st_size > 10_000 and (out / "error_vs_parameters.png").exists()


def test_summary_counts_what_the_rows_say(cli_sweep):
    _, out, summary, _ = cli_sweep
    got = rows(out)
    th = summary["threshold_m"]
    for c, s in summary["controllers"].items():
        mine = sorted(r["steady_rms_error_m"] for r in got if r["controller"] == c)
        assert s["flights"] == 4 and s["max"] == mine[-1] and s["p50"] == mine[1]
        assert s["success"] == sum(e <= th for e in mine)
    worst = max(got, key=lambda r: r["steady_rms_error_m"])
    assert (summary["worst"][0]["flight_id"], summary["worst"][0]["controller"]) == (worst["flight_id"], worst["controller"])


def test_rows_are_the_same_in_process_and_with_one_flight_per_task(cli_sweep, tmp_path):
    spec_path, out, _, _ = cli_sweep
    spec = load_spec(spec_path)
    outcome = run_sweep(spec, tmp_path / "inline", workers=1)
    assert outcome.flown == 4 and not outcome.interrupted
    assert same_rows(rows(tmp_path / "inline"), rows(out))
    assert len(list((out / "flights").glob("part-*.parquet"))) >= 2  # the CLI run did split


def test_replay_flies_the_row_again(cli_sweep):
    _, out, _, _ = cli_sweep
    r = quadlink_here("sweep", "--replay", out, 2, "--json")  # (the command's path, in this process)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)
    assert got["equal_to_dataset"] is True and got["differs"] == {}
    assert sorted(p.name for p in (out / "replay-2").glob("*.png")) == [
        "commands.png", "error.png", "estimates.png", "path_3d.png"]
    stored = [x for x in rows(out) if x["flight_id"] == 2]
    again = sorted((x.row for x in replay(out, 2)), key=lambda x: x["controller"])
    assert same_rows(again, stored)


def test_replay_names_a_row_that_does_not_match(cli_sweep, tmp_path, capsys):
    import shutil
    from quadlink.cli.main import main
    _, out, _, _ = cli_sweep
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    part = next(p for p in storage.part_files(copy) if 1 in pq.read_table(p).column("flight_id").to_pylist())
    table = pq.read_table(part)
    changed = table.to_pylist()
    for x in changed:
        x["steady_rms_error_m"] *= 1.0 + 1e-12  # one ulp-sized change is a difference
    pq.write_table(table.from_pylist(changed, schema=table.schema), part)
    assert main(["sweep", "--replay", str(copy), "1", "--controller", "bsc", "--no-plots"]) == 1
    assert "bsc: DIFFERS from its row in steady_rms_error_m" in capsys.readouterr().out
    assert not (copy / "replay-1").exists()


def test_flights_that_diverge_are_rows_not_a_crash(tmp_path):
    text = write_spec(tmp_path, flights=6).read_text().replace(
        "control_delay_s = 0.002", 'control_delay_s = { dist = "choice", values = [0.0, 0.12] }')
    spec = load_spec(write_spec(tmp_path, text=text))
    outcome = run_sweep(spec, tmp_path / "out", workers=1)
    assert outcome.flown == 6
    got = rows(tmp_path / "out")
    late = [r for r in got if r["control_delay_s"] > 0.1]
    on_time = [r for r in got if r["control_delay_s"] == 0.0]
    assert late and on_time, "the seed must draw both delays"
    assert all(r["diverged"] and r["crashed"] and "flipped" in r["crash"] for r in late)
    assert all(r["steady_rms_error_m"] != r["steady_rms_error_m"] or r["diverged"] for r in late)
    assert not any(r["diverged"] for r in on_time)
    s = summarize(storage.read_rows(tmp_path / "out"), spec)
    json.dumps(s, allow_nan=False)  # strict JSON: no NaN or infinity from the missing errors
    assert s["worst"][0]["steady_rms_error_m"] is None and s["worst"][0]["diverged"]
    assert sum(x["diverged"] for x in s["controllers"].values()) == len(late)
    assert s["controllers"]["bsc"]["breaks_on"] == "control_delay_s"


def test_a_flight_that_raises_is_a_row_with_its_error(tmp_path, monkeypatch):
    spec = load_spec(write_spec(tmp_path, flights=3))
    real = flights._simulate

    def flaky(name, scn, **kw):
        if scn.name.endswith("#1"):
            raise FloatingPointError("overflow in the test's engine")
        return real(name, scn, **kw)

    monkeypatch.setattr(flights, "_simulate", flaky)
    from quadlink.offline import batch
    real_batch = batch.fly_batch

    def flaky_batch(flights, ctrls):  # a batch that raises: its flights are flown alone
        if any(f.vehicle.mass_kg == flaky_mass for f in flights):
            raise FloatingPointError("in the batch")
        return real_batch(flights, ctrls)

    from quadlink.sweep.sampling import make_flight
    flaky_mass = make_flight(spec, spec.scenario(), 1).scenario.true_vehicle.mass_kg
    monkeypatch.setattr(batch, "fly_batch", flaky_batch)
    run_sweep(spec, tmp_path / "out", workers=1, per_task=3)
    got = rows(tmp_path / "out")
    assert len(got) == 6
    bad = [r for r in got if r["error"]]
    assert [r["flight_id"] for r in bad] == [1, 1] and all(r["diverged"] for r in bad)
    assert bad[0]["error"] == "FloatingPointError: overflow in the test's engine"
    assert summarize(storage.read_rows(tmp_path / "out"), spec)["controllers"]["bsc"]["errors"] == 1


def test_resume_checks_the_spec_and_extends_a_sweep(tmp_path):
    path = write_spec(tmp_path, flights=2)
    spec = load_spec(path)
    out = tmp_path / "out"
    run_sweep(spec, out, workers=1)
    with pytest.raises(ConfigError, match="holds a sweep already; pass --resume"):
        run_sweep(spec, out, workers=1)
    other = write_spec(tmp_path / "b", text=path.read_text().replace("seed = 7", "seed = 8"))
    r = quadlink("sweep", other, "--out", out, "--resume", "--no-plots")
    assert r.returncode == 2
    assert f"--resume {out}: that sweep was made from another spec" in r.stderr
    assert "seed (7 then, 8 now)" in r.stderr
    more = run_sweep(load_spec(path, flights=4), out, workers=1, resume=True)
    assert (more.flown, more.skipped) == (2, 2)
    fresh = tmp_path / "fresh"
    run_sweep(load_spec(path, flights=4), fresh, workers=1)
    assert same_rows(rows(out), rows(fresh))


def test_progress_line_shows_done_rate_eta_and_success_per_controller():
    clock = iter([0.0, 10.0, 20.0]).__next__
    buf = io.StringIO()
    bar = Progress(10, ("bsc", "pid"), 0.05, stream=buf, clock=clock)
    bar([{"flight_id": 0, "controller": "bsc", "steady_rms_error_m": 0.01, "diverged": False},
         {"flight_id": 0, "controller": "pid", "steady_rms_error_m": 0.2, "diverged": False},
         {"flight_id": 1, "controller": "bsc", "steady_rms_error_m": float("nan"), "diverged": True},
         {"flight_id": 1, "controller": "pid", "steady_rms_error_m": 0.01, "diverged": False}])
    line = buf.getvalue().strip()
    assert line == "sweep: 2/10 flights (20%), 0.20/s, ETA 40s | success (< 50 mm): bsc 50% pid 50%"


def test_a_worker_with_other_configs_stops_the_sweep_before_its_rows_are_written(tmp_path, monkeypatch):
    spec = load_spec(write_spec(tmp_path, flights=2))
    real = runner.run_task

    def elsewhere(spec, ids):
        ids, rows, _ = real(spec, ids)
        return ids, rows, "0" * 64  # as a worker with another controllers.toml would hash it

    monkeypatch.setattr(runner, "run_task", elsewhere)
    with pytest.raises(runner.SweepError, match="with other configs or another engine"):
        run_sweep(spec, tmp_path / "out", workers=1)
    assert storage.part_files(tmp_path / "out") == []


def _synthetic(spec, n: int, success_of) -> "pa.Table":
    """n flights of bsc whose success is success_of(i, mass_scale), the other quantities drawn
    at random: a summary's input with a known answer."""
    import numpy as np
    import pyarrow as pa
    rng = np.random.default_rng(3)
    out = []
    for i in range(n):
        values = {c: float(rng.uniform(0.0, 1.0)) for c in spec.columns}
        err = 0.01 if success_of(i, values["mass_scale"]) else 1.0
        out.append({"flight_id": i, "controller": "bsc", **values, "steady_rms_error_m": err + 1e-6 * i,
                    "diverged": False, "crashed": False, "crash": None, "error": None})
    return pa.Table.from_pylist(out, schema=storage.schema(spec))


def test_a_small_sample_summary_says_what_it_cannot_show(tmp_path, cli_sweep):
    _, _, summary, _ = cli_sweep  # a real 4-flight sweep: p90 and p99 are its maximum
    for s in summary["controllers"].values():
        assert s["quantiles_at_max"] == ["p90", "p99"] and s["p99"] == s["p90"] == s["max"]
    assert "p90 and p99 of 4 flights per controller are the maximum, not a percentile " \
           "(flights needed: p90 10, p99 100)" in summary["notes"]
    spec = load_spec(write_spec(tmp_path, flights=400, text=write_spec(tmp_path).read_text()
                                .replace('controllers = ["bsc", "absmc-ext"]', 'controllers = ["bsc"]')))
    coin = summarize(_synthetic(spec, 40, lambda i, m: i % 2 == 0), spec)  # success unrelated to all
    s = coin["controllers"]["bsc"]
    assert s["quantiles_at_max"] == ["p99"] and s["p99"] == s["max"]
    assert s["breaks_on"] is not None and s["breaks_on_noise"]  # some quarter split, by chance
    assert any("'breaks on' of bsc is within noise" in n for n in coin["notes"])
    assert f"{s['breaks_on']} (" in text(coin) and "; noise?)" in text(coin)
    assert "note: p99 of 40 flights per controller is the maximum" in text(coin)
    real = summarize(_synthetic(spec, 400, lambda i, m: m < 0.5), spec)  # heavier vehicles fail
    s = real["controllers"]["bsc"]
    assert s["breaks_on"] == "mass_scale" and not s["breaks_on_noise"]
    assert s["quantiles_at_max"] == [] and s["p99"] < s["max"] and real["notes"] == []


def test_the_summarys_rank_correlation_is_scipys_to_the_bit():
    # written out in numpy (no scipy.stats import in a sweep); ties, infinities and sizes
    from scipy.stats import spearmanr
    from quadlink.sweep.summary import _spearman
    rng = np.random.default_rng(0)
    for n in (3, 4, 5, 17, 64, 1000):
        for rep in range(4):
            x = rng.uniform(0.0, 1.0, n)
            x = np.round(x, 1) if rep % 2 else x  # ties
            y = rng.standard_normal(n) + rep * x
            y[::5] = np.inf if rep == 3 else y[::5]
            want = spearmanr(x, np.where(np.isfinite(y), y, 1e300)).statistic
            assert _spearman(x, y) == want, (n, rep)
    assert _spearman(np.ones(8), rng.standard_normal(8)) is None


def test_the_local_pool_forks_its_workers_from_a_fork_server_that_preloads_no_pyarrow():
    """The driver runs pyarrow's threads: a worker forked from it could inherit a lock held by
    one of them and deadlock (Python 3.12 warns). The pool's workers come from a fork server
    instead, which loads only quadlink.sweep.preload (test_sweep_interrupt.py checks, on a real
    sweep, that the fork server runs one thread and never maps libarrow)."""
    import multiprocessing.forkserver
    pool = runner.LocalBackend(2)._new_pool()
    try:
        assert pool._mp_context.get_start_method() == "forkserver"
        assert multiprocessing.forkserver._forkserver._preload_modules == ["quadlink.sweep.preload"]
    finally:
        pool.shutdown()
    # what the fork server holds when it forks: the flying path loaded, one thread, no pyarrow
    probe = ("import sys, threading, quadlink.sweep.preload\n"
             "print('pyarrow' in sys.modules, threading.active_count(),"
             " open('/proc/self/status').read().split('Threads:')[1].split()[0])")
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300,
                       env=ENV, cwd=REPO)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.split() == ["False", "1", "1"], r.stdout
