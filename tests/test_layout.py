"""controllers.layout: a block declared once gives its offsets, packing and unpacking, and a
wrong packing names the field and what it needs."""
from __future__ import annotations

import pytest

import controllers.kernel as K
from controllers.absmc import GAINS, MEMORY
from controllers.layout import Layout


def test_offsets_follow_the_declaration_from_its_start():
    lay = Layout("g x", (("a", 3), ("b", 1), ("c", 2)), start=10)
    assert (lay["a"], lay["b"], lay["c"], lay.end, lay.size) == (10, 13, 14, 16, 6)
    assert lay.pack(a=(1, 2, 3), b=4, c=[5, 6]) == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    assert lay.zeros(b=7.0) == [0.0, 0.0, 0.0, 7.0, 0.0, 0.0]
    arr = [0.0] * 10 + [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    assert lay.unpack(arr) == {"a": (1.0, 2.0, 3.0), "b": 4.0, "c": (5.0, 6.0)}


@pytest.mark.parametrize("kw, words", [
    (dict(a=(1, 2), b=1, c=(1, 2)), "a needs 3 values, not 2"),
    (dict(a=(1, 2, 3), c=(1, 2)), "missing ['b']"),
    (dict(a=(1, 2, 3), b=1, c=(1, 2), d=0), "unknown ['d']"),
])
def test_a_wrong_packing_names_the_field(kw, words):
    lay = Layout("g x", (("a", 3), ("b", 1), ("c", 2)))
    with pytest.raises(ValueError, match=words.replace("[", r"\[").replace("]", r"\]")):
        lay.pack(**kw)


def test_a_bad_declaration_or_field_is_refused_with_the_fields():
    with pytest.raises(ValueError, match="declared twice"):
        Layout("g x", (("a", 1), ("a", 2)))
    with pytest.raises(ValueError, match="size >= 1"):
        Layout("g x", (("a", 0),))
    with pytest.raises(KeyError, match="its fields: a"):
        Layout("g x", (("a", 1),))["b"]


def test_the_shared_blocks_tile_their_arrays():
    assert (K.N_INP, K.NOUT) == (24, 35)
    assert K.OUT["bias"] + 6 == K.NOUT and K.INP["yaw_acc_d"] + 1 == K.N_INP
    assert GAINS.start == K.G_LAW == K.MODEL.end and MEMORY.start == K.M_LAW == K.COMMON.end
    assert K.COMMON.size_of("last") == K.NOUT
