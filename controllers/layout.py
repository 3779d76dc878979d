"""Declared layouts of the flat float64 arrays the compiled laws work on.

A block is declared once, as named fields with their sizes, in the order they sit in the
array; the offsets, the packing (Python values -> the block's floats, in order) and the
unpacking (the block's floats -> name -> float or tuple) all come from that declaration. The
compiled code reads the offsets as module constants (numba freezes a module's ints), e.g.
`O_C1 = OUT["c1"]`, so nothing is numbered by hand.

A law's own blocks start where the shared ones end (`Layout(..., start=G_LAW)`), and a law that
extends another starts its block at the other's `end`.
"""
from __future__ import annotations


class Layout:
    """Named consecutive fields of a flat array: Layout(name, (("field", size), ...), start)."""

    def __init__(self, name: str, fields, start: int = 0):
        self.name = name
        self.start = int(start)
        self._fields: dict[str, tuple[int, int]] = {}
        off = self.start
        for field, size in fields:
            if field in self._fields:
                raise ValueError(f"{name}: field {field!r} declared twice")
            if not (isinstance(size, int) and size >= 1):
                raise ValueError(f"{name}: field {field!r} needs a size >= 1, not {size!r}")
            self._fields[field] = (off, size)
            off += size
        self.end = off  # the first index after the block
        self.size = off - self.start

    def __getitem__(self, field: str) -> int:
        """The field's offset in the whole array."""
        try:
            return self._fields[field][0]
        except KeyError:
            raise KeyError(f"{self.name} has no field {field!r}; its fields: "
                           f"{', '.join(self._fields)}") from None

    def size_of(self, field: str) -> int:
        self[field]  # (the error naming the fields)
        return self._fields[field][1]

    @property
    def fields(self) -> tuple:
        return tuple(self._fields)

    def pack(self, **values) -> list:
        """The block's floats in declared order; every field exactly once, of its size (a
        scalar for size 1, a sequence otherwise)."""
        missing = [f for f in self._fields if f not in values]
        extra = [f for f in values if f not in self._fields]
        if missing or extra:
            raise ValueError(f"{self.name}: missing {missing}, unknown {extra} "
                             f"(its fields: {', '.join(self._fields)})")
        out = []
        for field, (_, size) in self._fields.items():
            v = values[field]
            if size == 1 and not isinstance(v, (tuple, list)):
                out.append(float(v))
                continue
            v = [float(x) for x in v]
            if len(v) != size:
                raise ValueError(f"{self.name}: {field} needs {size} values, not {len(v)}")
            out.extend(v)
        return out

    def zeros(self, **values) -> list:
        """pack() with every field not given at zero."""
        return self.pack(**{f: values.get(f, [0.0] * s if s > 1 else 0.0)
                            for f, (_, s) in self._fields.items()})

    def unpack(self, arr) -> dict:
        """field -> float (size 1) or tuple of floats, from the whole array `arr`."""
        out = {}
        for field, (off, size) in self._fields.items():
            if size == 1:
                out[field] = float(arr[off])
            else:
                out[field] = tuple(float(x) for x in arr[off:off + size])
        return out

    def __repr__(self) -> str:
        return (f"Layout({self.name!r}, [{self.start}, {self.end}): "
                + ", ".join(f"{f}[{s}]@{o}" for f, (o, s) in self._fields.items()) + ")")

