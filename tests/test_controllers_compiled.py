"""The Python face of the compiled laws: what it accepts, what it refuses, and that its state
is the arrays the offline engine flies (the laws themselves are pinned bit for bit by
tests/test_controllers_reference.py)."""
from __future__ import annotations

import math

import pytest

import controllers
from controllers.types import NonFiniteInput, Reference, State

MODEL = controllers.ModelParams()
FLOATS = State((0.1, 0.0, 1.0), (0.0, 0.2, 0.0), (0.01, -0.02, 0.3), (0.0, 0.1, 0.0))
REF = Reference((0.0, 0.0, 1.0), yaw_rad=0.25)


@pytest.mark.parametrize("name", controllers.NAMES)
def test_ints_lists_and_numpy_floats_give_what_floats_give(name):
    import numpy as np
    want = controllers.make_controller(name, MODEL).update(FLOATS, REF, 1e-3)
    odd = State([0.1, 0, 1], (0, 0.2, 0), (np.float64(0.01), -0.02, 0.3), (0, 0.1, 0))
    got = controllers.make_controller(name, MODEL).update(odd, REF, np.float64(1e-3))
    assert repr(got) == repr(want)


@pytest.mark.parametrize("bad", [
    State((0.1, 0.0), (0.0,) * 3, (0.0,) * 3, (0.0,) * 3),
    State(("north", 0.0, 1.0), (0.0,) * 3, (0.0,) * 3, (0.0,) * 3),
    State(None, (0.0,) * 3, (0.0,) * 3, (0.0,) * 3)], ids=["two-vector", "string", "none"])
def test_malformed_input_is_refused_with_a_type_error_naming_it(bad):
    c = controllers.make_controller("absmc-ext", MODEL)
    with pytest.raises(TypeError, match="must hold numbers in 3-vectors"):
        c.update(bad, REF, 1e-3)
    with pytest.raises(TypeError, match="dt must be a number of seconds"):
        c.update(FLOATS, REF, "1 ms")
    assert c.status.updates == 0


@pytest.mark.parametrize("name", controllers.NAMES)
def test_absurd_then_nan_input_holds_the_last_safe_command(name):
    c = controllers.make_controller(name, MODEL)
    nan = State((math.nan, 0.0, 1.0), (0.0,) * 3, (0.0,) * 3, (0.0,) * 3)
    huge = State((1e300, -1e300, 1e300), (1e300,) * 3, (0.1, 0.1, 0.1), (1e300,) * 3)
    last = c.update(FLOATS, REF, 1e-3)
    for s in (nan, huge, nan, FLOATS, nan):
        got = c.update(s, REF, 1e-3)
        values = (got.thrust_n, *got.moment_b_nm, *got.att_d_euler_rad, *got.rate_d_b_rad_s)
        assert all(math.isfinite(v) for v in values)
        if s is nan:
            assert got.diag.held and values == (last.thrust_n, *last.moment_b_nm,
                                                *last.att_d_euler_rad, *last.rate_d_b_rad_s)
            assert c.status.held
        else:
            last = got
    assert c.status.updates in (2, 3)  # the absurd input flew (finite) or was held
    c.reset()
    with pytest.raises(NonFiniteInput, match="pos_w_m"):
        c.update(State((math.nan, 0.0, 1.0), (0.0,) * 3, (0.0,) * 3, (0.0,) * 3), REF, 1e-3)


def test_the_arrays_are_the_controllers_state():
    c = controllers.make_controller("pid", MODEL)
    g, mem = c.arrays
    c.update(FLOATS, REF, 1e-3)
    assert mem.base is c.arrays[1].base and c.status.updates == 1
    mem[:] = 0.0  # what an engine does to it, the Python face sees
    assert c.status.updates == 0
    c.sync()
    with pytest.raises(NonFiniteInput):  # no last command any more
        c.update(State((math.nan, 0.0, 1.0), (0.0,) * 3, (0.0,) * 3, (0.0,) * 3), REF, 1e-3)


def test_a_gain_swap_keeps_the_array_and_changes_the_command():
    import dataclasses
    c = controllers.make_controller("bsc", MODEL)
    g = c.arrays[0]
    a = c.update(FLOATS, REF, 1e-3)
    c.reset()
    c.set_gains(dataclasses.replace(c.gains, a0_pos_1_s=(5.0, 5.0, 5.0)))
    assert c.arrays[0] is g
    assert c.update(FLOATS, REF, 1e-3).thrust_n != a.thrust_n
