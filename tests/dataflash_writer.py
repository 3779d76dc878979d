"""Test helper: a minimal ArduPilot dataflash (.BIN) writer, so the score tests read a synthetic
log through the real reader (pymavlink's DFReader): FMT records, then messages, each a
0xA3 0x95 header, its type and its packed fields."""
from __future__ import annotations

import struct
from pathlib import Path

# DFReader's format characters, packed as ArduPilot packs them (scaled ones as integers)
_PACK = {"Q": "Q", "q": "q", "d": "d", "f": "f", "I": "I", "i": "i", "B": "B", "b": "b",
         "H": "H", "h": "h", "L": "i", "e": "i", "c": "h", "C": "H", "Z": "64s", "N": "16s", "n": "4s"}
_SCALE = {"L": 1e7, "e": 100.0, "c": 100.0, "C": 100.0}
HEAD = b"\xa3\x95"
FMT_ID = 128


class DataflashWriter:
    """messages: {name: (format chars, "Col1,Col2,...")}; then `write(name, **values)` (scaled
    fields in their units: degrees for L, metres for e) and `close()`."""

    def __init__(self, path: Path | str, messages: dict):
        self.f = Path(path).open("wb")
        self.kinds = {}
        for i, (name, (fmt, cols)) in enumerate(messages.items()):
            mid = FMT_ID + 1 + i
            st = struct.Struct("<" + "".join(_PACK[c] for c in fmt))
            self.kinds[name] = (mid, fmt, cols.split(","), st)
            self.f.write(HEAD + bytes([FMT_ID]) + struct.pack(
                "<BB4s16s64s", mid, 3 + st.size, name.encode(), fmt.encode(), cols.encode()))

    def write(self, name: str, truncate: bool = False, **values) -> None:
        """truncate: scaled fields cut toward zero, as ArduPilot's integer cast does for values
        it holds as doubles (SITL's SIM lat/lon); otherwise rounded (values held as integers)."""
        mid, fmt, cols, st = self.kinds[name]
        packed = []
        for c, col in zip(fmt, cols):
            v = values[col]
            if c in _SCALE:
                v = int(v * _SCALE[c]) if truncate else int(round(v * _SCALE[c]))
            elif c in ("Z", "N", "n"):
                v = str(v).encode()
            packed.append(v)
        self.f.write(HEAD + bytes([mid]) + st.pack(*packed))

    def close(self) -> None:
        self.f.close()
