"""The registry is the list of laws: every registered class names its compiled law, the offline
engine's static dispatch chain is pinned to its LAWS tuple (numba needs the chain written out),
and a new law, one file plus its registry entry (tests/toy_law.py, docs/laws.md), flies."""
from __future__ import annotations

import ast
import inspect
import math
import textwrap

import pytest

import controllers
from controllers.wrapper import ControllerBase
from quadlink.offline import engine as E
from quadlink.offline.scenarios import load_scenario
from quadlink.offline.simulate import simulate

import toy_law


def _chain() -> dict:
    """law number -> the function name `_law` calls for it, read from its source."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(E._law.py_func)))
    out = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.If):
            test = node.test
            assert (isinstance(test, ast.Compare) and isinstance(test.left, ast.Name)
                    and test.left.id == "law" and isinstance(test.ops[0], ast.Eq)), ast.dump(test)
            ret = node.body[0]
            assert isinstance(ret, ast.Return) and isinstance(ret.value, ast.Call), ast.dump(ret)
            out[test.comparators[0].value] = ret.value.func.id
    return out


def test_the_engine_chain_calls_law_i_for_number_i():
    assert _chain() == {i: fn.__name__ for i, fn in enumerate(E.LAWS)}, (
        "quadlink/offline/engine.py: _law must call LAWS[i] for law == i, each law once")


@pytest.mark.parametrize("name", controllers.NAMES)
def test_every_registered_law_is_compiled_into_the_engine(name):
    cls, _ = controllers.REGISTRY[name]
    assert issubclass(cls, ControllerBase)
    assert E.compiled_in(cls), (f"{name}: add {cls._law.__name__} to LAWS and _law in "
                                f"quadlink/offline/engine.py (docs/laws.md)")
    ctrl = controllers.make_controller(name, controllers.ModelParams())
    assert E.LAWS[E.law_of(ctrl)] is cls._law


def test_every_law_in_the_engine_is_registered():
    registered = {cls._law for cls, _ in controllers.REGISTRY.values()}
    assert set(E.LAWS) == registered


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
    with pytest.raises(TypeError, match="add it to LAWS and _law"):
        E.law_of(ctrl)  # the compiled engine says what it needs
