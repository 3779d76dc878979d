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

`install()` also loads the project's cached functions (the vehicle's too) without numba's registry refresh
(`_lean_load_overload`): the refresh imports and registers numba's whole typing and lowering
library (~40 modules, 0.15-0.2 s of every process's first flight here), which only compiling
needs; machine code read from the cache needs the runtime (NRT) it links against and nothing
else. A cache miss compiles as usual (numba's compiler refreshes first). And the runtime's own
few functions (numba compiles them with LLVM in every process, ~20 ms here) are cached too
(`cached_nrt_functions`), keyed by their IR, numba, llvmlite and the CPU.
"""
from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import pickle
import sys
import tempfile
from pathlib import Path

import llvmlite
import numba
from numba.core import caching
from numba.core.runtime import nrt, nrtdynmod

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


@functools.lru_cache(maxsize=None)
def is_project_file(py_file: str) -> bool:
    """Whether a compiled function's source is one of the project's (the vehicle's too)."""
    try:
        rel = Path(py_file).resolve().relative_to(ROOT)
    except ValueError:
        return False
    return rel.parts[0] in PACKAGES


@functools.lru_cache(maxsize=None)
def _probe_writable(path: str) -> None:
    """numba's writability probe of a cache directory (a temporary file), once a process per
    directory instead of once per decorated function (~70 of them at every import)."""
    tempfile.TemporaryFile(dir=path).close()


class _ProjectStamp:
    def get_source_stamp(self):
        return compiled_sources_digest()

    def ensure_cache_path(self):
        path = self.get_cache_path()
        os.makedirs(path, exist_ok=True)
        _probe_writable(path)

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


_numba_load_overload = caching.Cache.load_overload
# LLVM symbols that only the refresh's imports define (numba.cpython.hashing adds its hash
# secret at import): cached code that names one loads the numba way, or LLVM would abort the
# process on an unresolved symbol
_REFRESH_SYMBOLS = (b"_numba_hashsecret_",)
LEAN_LOAD = True  # False: numba's own loading, NRT compiled (the benchmarks' baseline)
LEAN_LOADS: list[str] = []  # (the functions loaded without the refresh: tests read it)


def links_without_refresh(data) -> bool:
    """Whether cached data (numba's reduced CompileResult, its library as object code first)
    names no symbol that only numba's registry refresh defines."""
    try:
        name, kind, (obj, _bitcode) = data[0]
    except (TypeError, ValueError):
        return False  # (another layout: an unknown numba)
    return kind == "object" and not any(s in obj for s in _REFRESH_SYMBOLS)


def _lean_load_overload(self, sig, target_context):
    """numba's Cache.load_overload for the project's functions, without
    `target_context.refresh()` before a cached function is rebuilt (see the module docstring);
    anything else, and cached code that needs the refresh, loads the numba way."""
    if not (LEAN_LOAD and is_project_file(getattr(self._impl.locator, "_py_file", ""))):
        return _numba_load_overload(self, sig, target_context)
    nrt.rtsys.initialize(target_context)  # the runtime the machine code links against
    if not self._enabled:
        return None
    with self._guard_against_spurious_io_errors():  # (as numba's: Windows' sharing errors)
        data = self._cache_file.load(self._index_key(sig, target_context.codegen()))
        if data is None:
            return None  # a miss: the dispatcher compiles (and numba's compiler refreshes)
        if links_without_refresh(data):
            LEAN_LOADS.append(self._name)
        else:
            target_context.refresh()
        return self._impl.rebuild(target_context, data)


NRT_LOADS: list[str] = []  # (the runtime's cached object code read: tests read it)


def _nrt_cache_file(ir_text: str, codegen) -> Path | None:
    """Where the runtime's machine code for this IR, numba, llvmlite and CPU is cached: the
    project's cache directory (that of this file's functions), or None if none is writable."""
    key = hashlib.sha256("\0".join((numba.__version__, llvmlite.__version__, repr(codegen.magic_tuple()),
                                    ir_text)).encode()).hexdigest()[:20]
    for cls in LOCATORS:
        locator = cls.from_function(cached_nrt_functions, __file__)
        if locator is not None:
            return Path(locator.get_cache_path()) / f"nrt-{key}.nbo"
    return None


def cached_nrt_functions(ctx):
    """numba's nrtdynmod.compile_nrt_functions (the runtime's atomic reference counting, as an
    LLVM library), its object code read from the project's cache when it is there (written
    there the first time). Called under numba's compiler lock (by nrt.rtsys.initialize)."""
    ir_mod, library = nrtdynmod.create_nrt_module(ctx)
    path = _nrt_cache_file(str(ir_mod), ctx.codegen()) if LEAN_LOAD else None
    if path is not None and path.exists():
        try:
            cached = ctx.codegen().unserialize_library(pickle.loads(path.read_bytes()))
        except Exception:  # noqa: BLE001 (unreadable: compiled below, and rewritten)
            pass
        else:
            NRT_LOADS.append(str(path))
            return cached
    library.enable_object_caching()
    library.add_ir_module(ir_mod)
    library.finalize()
    if path is not None:
        tmp = path.with_name(f".{path.name}.{os.getpid()}")
        try:
            tmp.write_bytes(pickle.dumps(library.serialize_using_object_code()))
            os.replace(tmp, path)  # (whole or not at all: other processes may read it now)
        except OSError:
            tmp.unlink(missing_ok=True)
    return library


def install() -> None:
    classes = caching.CacheImpl._locator_classes
    if classes[:len(LOCATORS)] != list(LOCATORS):
        classes[:0] = LOCATORS
    caching.Cache.load_overload = _lean_load_overload
    nrtdynmod.compile_nrt_functions = cached_nrt_functions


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
