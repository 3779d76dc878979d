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


LEAN_PROBE = """
import json, sys
import numpy as np
from numba.core import base
refreshes = []
numba_refresh = base.BaseContext.refresh
def counted(self):
    refreshes.append(1)
    return numba_refresh(self)
base.BaseContext.refresh = counted
from controllers import jit
from quadlink.offline.scenarios import load_scenario
from quadlink.offline.simulate import simulate
res = simulate("absmc-ext", load_scenario("disturbed_unknown_drag"), duration_s=0.5)
from quadlink.offline import engine
out = {"lean": [n.split()[1] for n in jit.LEAN_LOADS], "refreshes": len(refreshes),
       "compiled": sum(engine._fly.stats.cache_misses.values()), "rms": res.metrics["rms_error_m"]}
# compiling after a lean load: numba's compiler refreshes (its typing and lowering need it)
from numba import njit
out["compiles_after"] = njit(lambda n: np.arange(n).sum())(4) == 6  # (links the runtime in)
out["nrt_cached"] = len(jit.NRT_LOADS)
out["refreshes_after_compile"] = len(refreshes)
print(json.dumps(out))
"""


def test_a_fresh_process_loads_the_cached_flight_without_numbas_refresh_and_still_compiles():
    """The first flight of a process loads the cached flight loop without numba's registry
    refresh (controllers/jit.py) and the runtime's functions from their cache, flies it, and a
    compilation afterwards still works and links that runtime in (numba's compiler refreshes
    then). Without the NRT initialised the load would abort the process."""
    import json

    def probe() -> dict:
        r = subprocess.run([sys.executable, "-c", LEAN_PROBE], cwd=ROOT, capture_output=True,
                           text=True, timeout=300)
        assert r.returncode == 0, r.stderr[-3000:]
        return json.loads(r.stdout.strip().splitlines()[-1])

    out = probe()
    if out["compiled"] or not out["nrt_cached"]:  # (nothing was cached yet: cached now)
        out = probe()
    assert "_fly" in out["lean"] and out["refreshes"] == 0, out
    assert out["rms"] > 0.0
    assert out["compiles_after"] is True and out["refreshes_after_compile"] >= 1, out
    assert out["nrt_cached"] == 1, out  # the runtime's functions read, not compiled again


def test_cached_code_naming_a_symbol_only_the_refresh_defines_loads_the_numba_way():
    def data(obj: bytes, kind: str = "object"):
        return ((("lib", kind, (obj, b"bitcode")),) + (None,) * 8)
    assert jit.links_without_refresh(data(b"\x7fELF...NRT_incref...sin..."))
    assert not jit.links_without_refresh(data(b"\x7fELF..._numba_hashsecret_siphash_k0..."))
    assert not jit.links_without_refresh(data(b"BC", kind="bitcode"))
    assert not jit.links_without_refresh(((None,),))  # a layout this numba does not write
