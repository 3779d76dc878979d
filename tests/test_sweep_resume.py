"""`quadlink sweep --resume` finishes the sweep that was started: the spec and the flight count
come from the output folder (spec.json), `--flights` only ever extends it and says so, and a
finished sweep flies nothing. Real sweeps through the CLI's entry, in this process (one
worker: the flights are flown where the command runs, as in its own process), a few 3 s
flights each; the Ctrl-C is a real process."""
from __future__ import annotations

import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from quadlink.sweep.runner import run_sweep
from quadlink.sweep.spec import load_spec

from test_sweep_support import ENV, REPO, quadlink_here, rows, same_rows, write_spec

DRIVER = Path(__file__).resolve().parent / "sweep_signal_driver.py"  # a Ctrl-C at one moment

SPEC_FLIGHTS = 1000  # what the spec file says; every sweep here flies a few of them


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The spec, and its first 4 flights flown uninterrupted in this process."""
    tmp = tmp_path_factory.mktemp("reference")
    path = write_spec(tmp, flights=SPEC_FLIGHTS)
    run_sweep(load_spec(path, flights=4), tmp / "whole", workers=1)
    return path, rows(tmp / "whole")


def sweep(*args):
    return quadlink_here("sweep", *args, "--workers", 1, "--no-plots")


def test_resume_on_a_finished_sweep_flies_nothing(tmp_path, reference):
    spec, whole = reference
    out = tmp_path / "out"
    assert sweep(spec, "--flights", 3, "--out", out).returncode == 0
    before = {p.name: p.stat().st_mtime_ns for p in (out / "flights").glob("part-*")}
    for args in ((spec, "--out", out, "--resume"), ("--out", out, "--resume")):  # with and without SPEC
        r = sweep(*args)
        assert r.returncode == 0, r.stderr
        assert f"quadlink sweep: nothing to do: 3 of 3 flights are in {out}" in r.stderr
        assert "sweep small on disturbed: 3 of 3 flights" in r.stdout  # the summary, as after a sweep
        assert {p.name: p.stat().st_mtime_ns for p in (out / "flights").glob("part-*")} == before
    assert f"the sweep in {out} has 3 flights ({spec} says {SPEC_FLIGHTS}): completing those 3" in \
        sweep(spec, "--out", out, "--resume").stderr
    assert same_rows(rows(out), whole[:6])  # 3 flights x 2 controllers


def test_flights_on_a_resume_only_extends_and_says_so(tmp_path, reference):
    spec, whole = reference
    out = tmp_path / "out"
    assert sweep(spec, "--flights", 2, "--out", out).returncode == 0
    r = sweep("--out", out, "--resume", "--flights", 4)  # no SPEC: the folder's
    assert r.returncode == 0, r.stderr
    assert f"quadlink sweep: extending the sweep in {out} from 2 to 4 flights (flights 0-1 stay as they are)" in r.stderr
    assert "resumed: 2 flights were done already, 2 flown now" in r.stderr
    assert same_rows(rows(out), whole)
    r = sweep("--out", out, "--resume", "--flights", 3)
    assert r.returncode == 2
    assert (f"quadlink sweep: error: --flights 3: the sweep in {out} has 4 flights, and --resume never "
            f"shrinks a sweep; drop --flights to complete those 4, or give more than 4 to extend it") in r.stderr
    assert "nothing to do: 4 of 4 flights" in sweep("--out", out, "--resume").stderr  # 4 recorded


def test_resume_without_a_spec_needs_a_sweep_in_out(tmp_path):
    r = sweep("--out", tmp_path / "empty", "--resume")
    assert r.returncode == 2
    assert f"--resume --out {tmp_path / 'empty'}: holds no sweep to complete (no spec.json); give a SPEC" in r.stderr
    r = sweep("--resume")
    assert r.returncode == 2 and "--resume --out DIR to complete a sweep" in r.stderr


def test_an_extension_stopped_before_it_began_hints_its_own_count(tmp_path, reference):
    """A Ctrl-C before OUT records the larger count: the hint carries it, so it still extends."""
    spec, whole = reference
    out = tmp_path / "out"
    assert sweep(spec, "--flights", 2, "--out", out).returncode == 0
    r = subprocess.run([sys.executable, str(DRIVER), "setup", str(spec), "--out", str(out), "--resume",
                        "--flights", "4", "--no-plots"], env=ENV, cwd=REPO, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 130, r.stderr
    assert f"interrupted; 2 of 4 flights are kept in {out}; finish with: quadlink sweep --out {out} " \
           f"--resume --flights 4" in r.stderr
    hint = r.stderr.split("finish with: ")[1].splitlines()[0]
    assert sweep(*shlex.split(hint)[2:]).returncode == 0
    assert same_rows(rows(out), whole)
