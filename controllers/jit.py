"""The compiled-code cache must notice a change in ANY compiled source a function can reach.

numba caches each `@njit(cache=True)` function with a stamp of its own source file only. A law
in controllers/absmc.py inlines the blocks of controllers/kernel.py, and the offline flight loop
(quadlink/offline/engine.py) inlines the laws, the physics and the trajectories: after an edit
or an upgrade that touches kernel.py alone, numba would load the old machine code for absmc.py
and the flight loop and fly the old law without a word. Here every compiled function of the
project is stamped with one digest of every compiled source file of the project (every .py file
under controllers/, sim_bridge/ and quadlink/ that uses njit, and the law registry
controllers/__init__.py, which numbers the engine's laws), so any change recompiles them all.
The vehicle's kernels (sim_bridge/) call nothing compiled outside their own file, so they keep
numba's own per-file stamp: that way the vehicle's processes, which may never import the
controllers, stamp them the same way as every other process (no recompiling back and forth).

`install()` puts these locators in front of numba's own; every stamped module that uses njit
calls it before its first decoration (a locator is chosen when a function is decorated):
controllers/kernel.py for the laws, and quadlink's compiled modules themselves.
Files outside the project keep numba's default locators.
"""
from __future__ import annotations

import contextlib
import functools
import hashlib
import sys
from pathlib import Path

from numba.core import caching

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("controllers", "sim_bridge", "quadlink")  # whose compiled sources make the digest
STAMPED = ("controllers", "quadlink")  # whose compiled functions carry it
# the registry numbers the laws the offline engine's dispatch is compiled from (controllers.LAWS):
# a law added or reordered there must recompile the engine even if no compiled source changed
REGISTRY_FILE = ROOT / "controllers" / "__init__.py"


@functools.lru_cache(maxsize=1)
def compiled_sources_digest() -> bytes:
    """sha256 over the path and content of every compiled source file of the project."""
    h = hashlib.sha256()
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            text = path.read_bytes()
            if b"njit" in text or path == REGISTRY_FILE:
                h.update(path.relative_to(ROOT).as_posix().encode() + b"\0" + text + b"\0")
    return h.digest()


@functools.lru_cache(maxsize=None)  # (asked once per decorated function and locator)
def is_stamped_file(py_file: str) -> bool:
    try:
        rel = Path(py_file).resolve().relative_to(ROOT)
    except ValueError:
        return False
    return rel.parts[0] in STAMPED


class _ProjectStamp:
    def get_source_stamp(self):
        return compiled_sources_digest()

    @classmethod
    def from_function(cls, py_func, py_file):
        if not is_stamped_file(py_file):
            return None
        return super().from_function(py_func, py_file)


class ProjectUserProvidedLocator(_ProjectStamp, caching.UserProvidedCacheLocator):
    """NUMBA_CACHE_DIR, when the user sets it."""


class ProjectInTreeLocator(_ProjectStamp, caching.InTreeCacheLocator):
    """__pycache__ beside the source (a checkout, or a writable install)."""


class ProjectUserWideLocator(_ProjectStamp, caching.UserWideCacheLocator):
    """The user's cache directory (a read-only install)."""


LOCATORS = (ProjectUserProvidedLocator, ProjectInTreeLocator, ProjectUserWideLocator)


def install() -> None:
    classes = caching.CacheImpl._locator_classes
    if classes[:len(LOCATORS)] != list(LOCATORS):
        classes[:0] = LOCATORS


@contextlib.contextmanager
def without_scipy_blas():
    """numba's first compile or cache load in a process imports scipy.linalg (0.13-0.25 s
    here) only to learn whether np.dot and np.linalg may be compiled; no compiled function
    of the project uses them. Within this block that import fails at once (numba then leaves
    linear algebra out, as without scipy); afterwards scipy.linalg imports as usual. Where
    scipy.linalg is already loaded, nothing changes."""
    if "scipy.linalg" in sys.modules:
        yield
        return
    sys.modules["scipy.linalg"] = None  # "import scipy.linalg..." raises ImportError
    try:
        yield
    finally:
        if sys.modules.get("scipy.linalg", 0) is None:
            del sys.modules["scipy.linalg"]
