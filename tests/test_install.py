"""A normal install works: the wheel carries the package and its default configs, and the
commands run from it with no checkout in sight.

The wheel is built from this checkout, installed into a fresh venv in a temporary directory
(its dependencies taken from the running environment's site-packages, so the test needs no
network), and `quadlink simulate` and `quadlink demo` are run there from a directory outside the
checkout. The wheel's contents are checked in the default run; flying from it compiles the
flight engine afresh (numba caches per installed file), so that runs with the soaks."""
from __future__ import annotations

import json
import os
import shutil
import site
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    # Built from a copy: setuptools writes build/ and *.egg-info into the source tree, and two
    # test workers building from the checkout at once collide there ("File exists").
    src = tmp_path_factory.mktemp("src") / "quadlink"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        ".git", ".venv", "build", "dist", "*.egg-info", "__pycache__", ".pytest_cache", "quadlink-logs"))
    out = tmp_path_factory.mktemp("wheel")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                        "-q", "-w", str(out), str(src)], capture_output=True, text=True,
                       timeout=180)
    assert r.returncode == 0, r.stderr
    (whl,) = out.glob("quadlink-*.whl")
    return whl


@pytest.fixture(scope="module")
def installed(wheel, tmp_path_factory) -> Path:
    """A fresh venv holding only the wheel; the dependencies come from this environment's
    site-packages through a .pth file (whose own .pth files, such as an editable install's
    finder, are not processed from there)."""
    venv = tmp_path_factory.mktemp("venv") / "v"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True,
                   timeout=120)
    py = venv / "bin" / "python"
    purelib = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             capture_output=True, text=True, check=True).stdout.strip()
    deps = [p for p in site.getsitepackages() + [sysconfig.get_paths()["purelib"]] if Path(p).is_dir()]
    Path(purelib, "quadlink_test_deps.pth").write_text("\n".join(dict.fromkeys(deps)) + "\n")
    r = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps",
                        "--no-index", "-q", str(wheel)], capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stderr
    return venv


def run(venv: Path, cwd: Path, *args, timeout=180) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    env["MPLBACKEND"] = "Agg"
    return subprocess.run([str(venv / "bin" / "quadlink"), *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=timeout)


def test_the_wheel_carries_the_default_configs_and_no_benchmarks(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    assert "quadlink/configs/vehicle.toml" in names
    assert "quadlink/configs/scenarios/nominal.toml" in names
    for sub in ("scenarios", "sweeps", "gains", "profiles"):  # every bundled config file
        for f in (ROOT / "configs" / sub).glob("*.toml"):
            assert f"quadlink/configs/{sub}/{f.name}" in names, f"configs/{sub}/{f.name} is not in the wheel"
    assert not [n for n in names if n.startswith("benchmarks/")]
    assert "quadlink/cli/main.py" in names and "quadlink/base/config.py" in names


def test_the_wheel_carries_every_package_of_the_source_tree(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for pkg in ("controllers", "sim_bridge", "quadlink"):
        for init in (ROOT / pkg).rglob("__init__.py"):
            rel = init.relative_to(ROOT).as_posix()
            assert rel in names, f"{rel} is not in the wheel: add its package to pyproject.toml"


@pytest.mark.soak  # a fresh install compiles the flight engine (its cache is per install): ~1 min
def test_simulate_and_demo_run_from_the_wheel_outside_the_checkout(installed, tmp_path):
    where = subprocess.run([str(installed / "bin" / "python"), "-c",
                            "import quadlink.base.config as c, quadlink; print(c.CONFIG_DIR); print(quadlink.__file__)"],
                           cwd=tmp_path, capture_output=True, text=True, check=True).stdout.split()
    assert not where[0].startswith(str(ROOT)) and not where[1].startswith(str(ROOT)), where
    r = run(installed, tmp_path, "simulate", "--scenario", "nominal", "--duration", "3", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["scenario"] == "nominal"
    r = run(installed, tmp_path, "demo", "--out", str(tmp_path / "demo"), "--no-offline")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "completed" in r.stdout
    assert (tmp_path / "demo" / "figures" / "path_3d.png").is_file()


def test_bench_from_the_wheel_says_it_needs_a_checkout(installed, tmp_path):
    r = run(installed, tmp_path, "bench", "--quick")
    assert r.returncode == 2
    assert "source checkout" in r.stderr
