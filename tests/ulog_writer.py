"""Test helper: a minimal ULog writer (the file format PX4 logs in), so the score tests read a
synthetic .ulg through the real reader (pyulog). Writes the header, flag bits, info strings,
formats, subscriptions and data messages; nothing else (no parameters, no logged strings)."""
from __future__ import annotations

import struct
from pathlib import Path

_TYPES = {"uint64_t": "Q", "int64_t": "q", "uint32_t": "I", "int32_t": "i", "uint16_t": "H",
          "int16_t": "h", "uint8_t": "B", "int8_t": "b", "float": "f", "double": "d", "bool": "?"}


class ULogWriter:
    """topics: {name: [(type, field), ...]} (the first field must be `uint64_t timestamp`);
    then `data(name, **values)` in time order, and `close()`."""

    def __init__(self, path: Path | str, topics: dict, info: dict | None = None):
        self.f = Path(path).open("wb")
        self.f.write(b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", 0))
        self._msg(b"B", bytes(16) + struct.pack("<3Q", 0, 0, 0))
        for key, value in (info or {}).items():
            v = value.encode()
            k = f"char[{len(v)}] {key}".encode()
            self._msg(b"I", bytes([len(k)]) + k + v)
        self.layout = {}
        for name, fields in topics.items():
            assert fields[0] == ("uint64_t", "timestamp"), "ULog data starts with its timestamp"
            self._msg(b"F", (name + ":" + "".join(f"{t} {n};" for t, n in fields)).encode())
            self.layout[name] = ([n for _, n in fields], "<" + "".join(_TYPES[t] for t, _ in fields))
        for msg_id, name in enumerate(topics):
            self._msg(b"A", struct.pack("<BH", 0, msg_id) + name.encode())
        self.ids = {name: i for i, name in enumerate(topics)}

    def _msg(self, kind: bytes, payload: bytes) -> None:
        self.f.write(struct.pack("<H", len(payload)) + kind + payload)

    def data(self, name: str, **values) -> None:
        names, fmt = self.layout[name]
        self._msg(b"D", struct.pack("<H", self.ids[name]) + struct.pack(fmt, *(values[n] for n in names)))

    def close(self) -> None:
        self.f.close()
