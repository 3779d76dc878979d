"""A real `python -m quadlink sweep` process killed with SIGKILL halfway loses at most the parts
in flight, and `--resume` completes it to the very dataset of an uninterrupted run without
flying a finished flight again; Ctrl-C (SIGINT) and SIGTERM stop it cleanly, at any moment,
with the summary and a hint that finishes the sweep that was started."""
from __future__ import annotations

import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from quadlink.sweep import storage
from quadlink.sweep.runner import run_sweep
from quadlink.sweep.spec import load_spec

from test_sweep_support import ENV, REPO, SMALL, quadlink, quadlink_here, rows, same_rows, write_spec

FLIGHTS = 12


@pytest.fixture(scope="module")
def spec_and_whole(tmp_path_factory):
    """The spec, and its dataset flown uninterrupted in this process (the reference)."""
    tmp = tmp_path_factory.mktemp("whole")
    path = write_spec(tmp, flights=FLIGHTS)
    run_sweep(load_spec(path), tmp / "whole", workers=1)
    return path, rows(tmp / "whole")


def start(spec: Path, out: Path, *extra) -> subprocess.Popen:
    # SIGINT back to its default in the child, as from a terminal (a background job ignores it)
    return subprocess.Popen([sys.executable, "-m", "quadlink", "sweep", str(spec), "--out", str(out),
                             "--workers", "2", "--no-plots", *extra], env=ENV, cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def wait_for_parts(out: Path, n: int, proc: subprocess.Popen, timeout_s: float = 120.0) -> int:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        have = len(list((out / "flights").glob("part-*.parquet"))) if (out / "flights").exists() else 0
        if have >= n:
            return have
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.01)
    raise AssertionError(f"no {n} parts after {timeout_s} s")


def children(pid: int) -> list[int]:
    try:
        return [int(p) for p in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def pool_workers(pid: int) -> list[int]:
    """The sweep's worker processes: children of its pool's fork server, itself a child of the
    sweep (beside multiprocessing's resource tracker)."""
    return [w for c in children(pid) for w in children(c)]


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


def part_ids(out: Path) -> dict[str, list[int]]:
    return {p.name: sorted(set(pq.read_table(p, columns=["flight_id"]).column("flight_id").to_pylist()))
            for p in sorted((out / "flights").glob("part-*.parquet"))}


def test_sigkill_halfway_then_resume_gives_the_uninterrupted_dataset(tmp_path, spec_and_whole):
    spec_path, whole = spec_and_whole
    out = tmp_path / "killed"
    proc = start(spec_path, out)
    wait_for_parts(out, 2, proc)
    workers = children(proc.pid) + pool_workers(proc.pid)
    assert len(pool_workers(proc.pid)) == 2
    # the workers' parent, the fork server, never loaded pyarrow and runs one thread: a fork
    # from it cannot inherit a lock held by another thread
    server = [c for c in children(proc.pid) if b"forkserver" in Path(f"/proc/{c}/cmdline").read_bytes()]
    assert len(server) == 1
    assert "Threads:\t1\n" in Path(f"/proc/{server[0]}/status").read_text()
    assert "libarrow" not in Path(f"/proc/{server[0]}/maps").read_text()
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate()
    before = part_ids(out)
    assert 2 <= len(before) < FLIGHTS, "the sweep finished before it was killed: make it longer"
    deadline = time.monotonic() + 10.0
    while any(alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert workers and not any(alive(w) for w in workers), "workers outlived their killed driver"
    done = {i for ids in before.values() for i in ids}
    r = quadlink("sweep", spec_path, "--out", out, "--workers", 2, "--resume", "--no-plots")
    assert r.returncode == 0, r.stderr
    assert f"resumed: {len(done)} flights were done already, {FLIGHTS - len(done)} flown now" in r.stderr
    after = part_ids(out)
    assert all(after[name] == ids for name, ids in before.items())  # finished parts untouched
    flown = [i for ids in after.values() for i in ids]
    assert sorted(flown) == list(range(FLIGHTS))  # every flight once: none flown twice
    assert not list((out / "flights").glob(".tmp-*"))
    assert same_rows(rows(out), whole)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_or_sigterm_stops_cleanly_and_keeps_what_finished(tmp_path, spec_and_whole, sig):
    spec_path, _ = spec_and_whole
    out = tmp_path / "stopped"
    proc = start(spec_path, out, "--json")
    wait_for_parts(out, 1, proc)
    os.kill(proc.pid, sig)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    kept = part_ids(out)
    assert 1 <= len(kept) < FLIGHTS
    assert "interrupted" in stderr and f"--out {out} --resume" in stderr
    assert '"interrupted": true' in stdout
    assert "Traceback" not in stderr


LONG_FLIGHTS = 60  # 20 s flights: the compiled engine must not finish them all before the kill


@pytest.fixture(scope="module")
def long_spec_and_whole(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("long")
    text = SMALL.format(flights=LONG_FLIGHTS, extra="").replace("duration_s = 3.0", "duration_s = 20.0")
    assert "duration_s = 20.0" in text
    path = write_spec(tmp, text=text)
    run_sweep(load_spec(path), tmp / "whole", workers=1)
    return path, rows(tmp / "whole")


def test_a_local_worker_that_dies_is_replaced_and_its_task_flown_again(tmp_path, long_spec_and_whole):
    spec_path, whole = long_spec_and_whole
    out = tmp_path / "worker-killed"
    proc = start(spec_path, out)
    wait_for_parts(out, 1, proc)
    victims = pool_workers(proc.pid)
    assert victims
    os.kill(victims[0], signal.SIGKILL)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0, stderr
    assert "a worker died;" in stderr and "flown again on new workers" in stderr
    flown = [i for ids in part_ids(out).values() for i in ids]
    assert sorted(flown) == list(range(LONG_FLIGHTS))
    assert same_rows(rows(out), whole)


def test_a_second_sweep_into_the_same_directory_is_refused(tmp_path):
    spec_path = write_spec(tmp_path, flights=2000)  # far from done while the test runs
    out = tmp_path / "busy"
    proc = start(spec_path, out)
    try:
        wait_for_parts(out, 1, proc)
        # the second sweep in this process: a process of its own is not what is tested (the
        # lock is held by another process either way)
        r = quadlink_here("sweep", spec_path, "--out", out, "--resume", "--no-plots")
        assert proc.poll() is None, "the first sweep must still be running"
        assert r.returncode == 2, r.stderr
        assert f"--out {out}: another quadlink sweep (pid {proc.pid}) is writing there" in r.stderr
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.communicate()
    storage.SweepLock(out).close()  # the kernel dropped the killed sweep's lock (else ConfigError)


# A Ctrl-C at each moment of a sweep, sent by the sweep's own process at that very moment
# (tests/sweep_signal_driver.py), so each case is the same every run. The spec says 1000
# flights and the sweep flies 8 (one per task): the hint must finish those 8.
DRIVER = Path(__file__).resolve().parent / "sweep_signal_driver.py"
HINTED = 8


@pytest.fixture(scope="module")
def hinted_spec_and_whole(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("hinted")
    path = write_spec(tmp, flights=1000)
    run_sweep(load_spec(path, flights=HINTED), tmp / "whole", workers=1)
    return path, rows(tmp / "whole")


@pytest.mark.parametrize("moment,group,kept", [
    ("start", False, 0),     # OUT made, nothing flown yet
    ("part2", False, 2),     # mid-sweep
    ("write2", False, 2),    # while a part is written: that part is finished work, kept whole
    ("twice", False, 2),     # a second Ctrl-C while the workers are stopped
    ("part2", True, 2),      # a terminal's Ctrl-C: to the workers too
    ("summary", False, HINTED),  # after the last flight, while the summary is computed
])
def test_every_ctrl_c_gives_the_summary_and_a_hint_that_finishes_the_sweep(
        tmp_path, hinted_spec_and_whole, moment, group, kept):
    spec_path, whole = hinted_spec_and_whole
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, str(DRIVER), moment, *(["--group"] if group else []),
                        str(spec_path), "--flights", str(HINTED), "--out", str(out), "--workers", "2",
                        "--no-plots"], env=ENV, cwd=REPO, capture_output=True, text=True, timeout=120,
                       start_new_session=True)  # --group signals this session's group only
    assert r.returncode == 130, r.stderr
    assert "Traceback" not in r.stderr
    assert f"sweep small on disturbed: {kept} of {HINTED} flights" in r.stdout  # the summary
    assert f"quadlink sweep: interrupted; {kept} of {HINTED} flights are kept in {out}" in r.stderr
    flown = sorted(i for ids in part_ids(out).values() for i in ids)
    assert len(flown) == kept and not list((out / "flights").glob(".tmp-*"))
    if kept == HINTED:
        assert "every flight had finished: nothing is left to fly" in r.stderr
        return
    hint = r.stderr.split("finish with: ")[1].splitlines()[0]
    assert hint == f"quadlink sweep --out {out} --resume"
    done = quadlink(*shlex.split(hint)[1:], "--workers", 1, "--no-plots")
    assert done.returncode == 0, done.stderr
    assert f"resumed: {kept} flights were done already, {HINTED - kept} flown now" in done.stderr
    assert same_rows(rows(out), whole)  # those 8, not the spec's 1000


def test_a_ctrl_c_before_the_sweep_starts_writes_nothing_and_says_so(tmp_path, hinted_spec_and_whole):
    spec_path, _ = hinted_spec_and_whole
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, str(DRIVER), "setup", str(spec_path), "--out", str(out),
                        "--no-plots"], env=ENV, cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 130, r.stderr
    assert "interrupted before the sweep started: nothing was flown or written" in r.stderr
    assert "Traceback" not in r.stderr and not out.exists()
