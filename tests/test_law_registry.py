"""The registry is the list of laws: every registered class names its compiled law, the offline
engine numbers the laws by the registry (controllers.LAWS) and builds its dispatch from them,
and a new law, one file plus its registry entry (tests/toy_law.py, docs/laws.md), flies: here
registered at run time (the Python loop), and in the soak, written into a copy of the package
as a user would, through the compiled engine. That the engine's law number i flies LAWS[i] is
tests/test_engine.py's: every registered law, compiled against the Python loop, to 1e-9."""
from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import controllers
from controllers.wrapper import ControllerBase
from quadlink.offline import engine as E
from quadlink.offline.scenarios import load_scenario
from quadlink.offline.simulate import simulate

import toy_law

ROOT = Path(__file__).resolve().parents[1]


def test_the_engine_numbers_the_registry_laws_in_order_each_once():
    laws = []
    for cls, _ in controllers.REGISTRY.values():
        if cls._law not in laws:
            laws.append(cls._law)
    assert E.LAWS is controllers.LAWS and list(E.LAWS) == laws
    # absmc, absmc-ext and absmc-bias share one compiled law, so one number
    assert len(E.LAWS) < len(controllers.NAMES)


@pytest.mark.parametrize("name", controllers.NAMES)
def test_every_registered_law_is_compiled_into_the_engine(name):
    cls, _ = controllers.REGISTRY[name]
    assert issubclass(cls, ControllerBase)
    assert E.compiled_in(cls)
    ctrl = controllers.make_controller(name, controllers.ModelParams())
    assert E.LAWS[E.law_of(ctrl)] is cls._law


@pytest.fixture
def toy(monkeypatch):
    monkeypatch.setitem(controllers.REGISTRY, "toy", (toy_law.Toy, toy_law.ToyGains))
    return "toy"


def test_a_new_law_registered_flies_the_offline_engine_and_its_python_face(toy):
    scn = load_scenario("nominal")
    res = simulate(toy, scn, duration_s=12.0)  # not compiled into the engine: the Python loop
    assert res.metrics["crash"] is None and not res.metrics["diverged"]
    assert res.metrics["steady_rms_error_m"] < 0.01  # it tracks the helix
    assert math.isnan(res.log["c1_x"][-1])  # (no estimates: NaN, as every law without them)
    ctrl = controllers.make_controller(toy, scn.model)
    assert ctrl.status.updates == 0 and type(ctrl).__name__ == "Toy"
    with pytest.raises(TypeError, match="register it in controllers/__init__.py"):
        E.law_of(ctrl)  # the compiled engine says what it needs


# Run in a copy of the packages (tests/test_law_registry.py, soak): what is flown, printed as
# one line of repr()s for the test to read back.
_FLY = """
import controllers
from quadlink.offline import engine as E
from quadlink.offline.scenarios import load_scenario
from quadlink.offline.simulate import simulate
scn = load_scenario("nominal")
out = {"laws": [fn.__name__ for fn in E.LAWS]}
for name in [n for n in ("toy", "bsc", "absmc-robust") if n in controllers.REGISTRY]:
    assert E.compiled_in(controllers.REGISTRY[name][0]), name
    for engine in ("compiled", "python"):
        out[name, engine] = simulate(name, scn, duration_s=12.0, engine=engine).metrics[
            "steady_rms_error_m"]
print(repr(out))
"""


def _fly_in(tree: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    env.pop("NUMBA_CACHE_DIR", None)  # the copy's own __pycache__ (in-tree): as a checkout
    res = subprocess.run([sys.executable, "-c", _FLY], cwd=tree, env=env, capture_output=True,
                         text=True, timeout=1200)
    assert res.returncode == 0, res.stderr[-3000:]
    return eval(res.stdout.strip().splitlines()[-1])


@pytest.mark.soak
def test_a_new_law_is_one_file_and_its_registry_entry_and_the_compiled_engine_flies_it(tmp_path):
    """As a user changes a checkout, after a first run has cached the compiled engine: first the
    registry reordered (bsc moved to the end, no other file touched: the engine must not load
    its old numbering, since the registry file is in the cache's stamp), then the toy law's file
    copied into controllers/ with one registry line, first (every law's number moves again).
    Each time the compiled engine flies every law it is asked for as the Python loop does, and
    the old laws as before."""
    for part in ("controllers", "sim_bridge", "quadlink", "configs"):
        shutil.copytree(ROOT / part, tmp_path / part,
                        ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    init = tmp_path / "controllers" / "__init__.py"
    text = init.read_text()
    bsc = '    "bsc": (BSC, BscGains),\n'
    assert text.count("REGISTRY = {\n" + bsc) == 1 and text.count("\n}\nNAMES") == 1
    before = _fly_in(tmp_path)
    assert before["laws"][0] == "bsc_law"
    text = text.replace(bsc, "").replace("\n}\nNAMES", "\n" + bsc + "}\nNAMES")
    init.write_text(text)
    steps = {"reordered": _fly_in(tmp_path)}
    assert steps["reordered"]["laws"] == before["laws"][1:] + ["bsc_law"]
    shutil.copy(ROOT / "tests" / "toy_law.py", tmp_path / "controllers" / "toy.py")
    init.write_text(text.replace("REGISTRY = {\n", 'REGISTRY = {\n    "toy": (Toy, ToyGains),\n')
                    .replace("from .bsc import", "from .toy import Toy, ToyGains\nfrom .bsc import"))
    steps["added"] = _fly_in(tmp_path)
    assert steps["added"]["laws"] == ["toy_law"] + steps["reordered"]["laws"]
    for step, got in steps.items():
        for name in ("bsc", "absmc-robust"):
            assert got[name, "compiled"] == before[name, "compiled"], (step, name)
        for name in ("toy", "bsc", "absmc-robust"):
            if (name, "compiled") in got:
                c, p = got[name, "compiled"], got[name, "python"]
                assert abs(c - p) <= 1e-9 * abs(p), (step, name, c, p)
    assert steps["added"]["toy", "compiled"] < 0.01  # it tracks the helix
