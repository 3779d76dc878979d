"""The compiled-code cache follows every compiled source a function reaches (controllers/jit.py).

numba alone stamps a cached function with its own file: editing controllers/kernel.py would
leave the cached laws and the cached flight loop running the old code. These tests check the
stamp, which functions carry it, and, end to end in a copy of the project, that an edit to
kernel.py alone changes what a cached law computes."""
from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from controllers import jit

ROOT = Path(__file__).resolve().parents[1]


def _dispatchers(module):
    """The module's cached compiled functions (an uncached one, as the engine's law dispatch
    chain, is compiled into the cached functions that call it and carries no stamp itself)."""
    return [v for v in vars(module).values()
            if hasattr(v, "py_func") and hasattr(getattr(v, "_cache", None), "_impl")]


def test_project_functions_carry_the_project_stamp_and_the_vehicle_keeps_its_own():
    import controllers.absmc
    import controllers.bsc
    import quadlink.offline.engine
    import quadlink.offline.refs
    import sim_bridge.kernel
    stamped = [d for m in (controllers.bsc, controllers.absmc, controllers.kernel,
                           quadlink.offline.engine, quadlink.offline.refs) for d in _dispatchers(m)]
    assert stamped and quadlink.offline.engine._fly in stamped
    assert quadlink.offline.engine._law not in stamped  # (built from the registry, uncached)
    for d in stamped:
        locator = d._cache._impl.locator
        assert isinstance(locator, jit.LOCATORS), (d.py_func.__qualname__, type(locator))
        assert locator.get_source_stamp() == jit.compiled_sources_digest()
    for d in _dispatchers(sim_bridge.kernel):
        assert not isinstance(d._cache._impl.locator, jit.LOCATORS), d.py_func.__qualname__


def test_the_digest_covers_every_compiled_source_and_nothing_else(tmp_path):
    compiled = {p.relative_to(ROOT).as_posix() for pkg in jit.PACKAGES
                for p in (ROOT / pkg).rglob("*.py") if b"njit" in p.read_bytes()}
    assert {"controllers/kernel.py", "sim_bridge/kernel.py", "quadlink/offline/engine.py"} <= compiled
    assert not jit.is_stamped_file(str(ROOT / "sim_bridge" / "kernel.py"))
    assert jit.is_stamped_file(str(ROOT / "controllers" / "bsc.py"))
    assert not jit.is_stamped_file(str(tmp_path / "elsewhere.py"))
    # the registry numbers the engine's laws: it is in the digest though it compiles nothing
    assert b"njit" not in jit.REGISTRY_FILE.read_bytes()
    h = jit.hashlib.sha256()
    for pkg in jit.PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            if rel in compiled or path == jit.REGISTRY_FILE:
                h.update(rel.encode() + b"\0" + path.read_bytes() + b"\0")
    assert h.digest() == jit.compiled_sources_digest()


PROBE = """
from controllers import ModelParams, make_controller
from controllers.types import Reference, State
c = make_controller("bsc", ModelParams())
s = State((0.1, -0.2, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
r = Reference((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0, 0.0)
print(repr(c.update(s, r, 0.001).thrust_n))
"""


@pytest.mark.soak  # compiles a law twice in a copy of the project
def test_an_edit_to_the_shared_kernel_alone_recompiles_the_cached_law(tmp_path):
    """In a copy of the project: fly one update (compiles and caches), edit only kernel.py
    (the gravity the position layer adds), run again: the cached law must see the edit."""
    shutil.copytree(ROOT / "controllers", tmp_path / "controllers",
                    ignore=shutil.ignore_patterns("__pycache__"))

    def thrust() -> float:
        r = subprocess.run([sys.executable, "-c", PROBE], cwd=tmp_path, capture_output=True,
                           text=True, timeout=300, env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(tmp_path)})
        assert r.returncode == 0, r.stderr
        return float(r.stdout.strip().splitlines()[-1])

    before = thrust()
    assert thrust() == before  # loaded from the cache
    kernel = tmp_path / "controllers" / "kernel.py"
    text = kernel.read_text()
    line = "        return m * sqrt(a2), phi_r, th_r, False\n"  # thrust_and_angles, no limit acting
    assert text.count(line) == 1
    kernel.write_text(text.replace(line, "        return 1.5 * m * sqrt(a2), phi_r, th_r, False\n"))
    after = thrust()  # bsc.py is untouched: numba alone would load its old machine code
    assert after == pytest.approx(1.5 * before, rel=1e-12), (before, after)
