"""Hand-built PX4 ULog and ArduPilot DataFlash files for tests (known positions and references).

Only the framing each format's own reader (pyulog, pymavlink's DFReader) parses: a ULog's
header, format ('F'), subscription ('A'), data ('D') and logging ('L') messages; a DataFlash
log's FMT records (type 128, the format DFReader knows built in) and records.
"""

from __future__ import annotations

import struct

ULOG_TYPES = {"uint64_t": "Q", "float": "f", "uint8_t": "B", "char": "s", "int32_t": "i"}


class ULogWriter:
    """``topic(name, fields)`` declares a topic (fields: [("float", "x"), ("float[4]", "q"), ...],
    the timestamp first implicitly); ``data(name, t_us, *values)``; ``log(t_us, level, text)``."""

    def __init__(self, t0_us: int = 0):
        self.defs = bytearray()
        self.body = bytearray()
        self.topics: dict[str, tuple[int, str]] = {}
        self.head = b"ULog\x01\x12\x35" + b"\x01" + struct.pack("<Q", t0_us)

    @staticmethod
    def _msg(kind: str, payload: bytes) -> bytes:
        return struct.pack("<HB", len(payload), ord(kind)) + payload

    def topic(self, name: str, fields) -> None:
        spec = "".join(f"{t} {n};" for t, n in [("uint64_t", "timestamp"), *fields])
        self.defs += self._msg("F", f"{name}:{spec}".encode())
        fmt = "<Q"
        for t, _n in fields:
            base, _, count = t.partition("[")
            k = int(count[:-1]) if count else 1
            fmt += f"{k}s" if base == "char" else ULOG_TYPES[base] * k
        msg_id = len(self.topics)
        self.topics[name] = (msg_id, fmt)
        self.body += self._msg("A", struct.pack("<BH", 0, msg_id) + name.encode())

    def data(self, name: str, t_us: int, *values) -> None:
        msg_id, fmt = self.topics[name]
        flat = []
        for v in values:
            flat += list(v) if isinstance(v, list | tuple) else [v]
        self.body += self._msg("D", struct.pack("<H", msg_id) + struct.pack(fmt, int(t_us), *flat))

    def log(self, t_us: int, level: int, text: str) -> None:
        self.body += self._msg("L", struct.pack("<BQ", ord("0") + level, int(t_us)) + text.encode())

    def write(self, path) -> None:
        with open(path, "wb") as f:
            f.write(self.head + bytes(self.defs) + bytes(self.body))


DF_CHARS = {"Q": 8, "f": 4, "B": 1, "Z": 64, "i": 4, "h": 2, "I": 4}


class DataFlashWriter:
    """``fmt(type, name, format, columns)`` then ``rec(name, *values)``."""

    def __init__(self):
        self.out = bytearray()
        self.formats: dict[str, tuple[int, str]] = {}

    def fmt(self, mtype: int, name: str, fmt: str, columns: str) -> None:
        length = 3 + sum(DF_CHARS[c] for c in fmt)
        self.out += b"\xa3\x95\x80" + struct.pack("<BB4s16s64s", mtype, length, name.encode(), fmt.encode(),
                                                 columns.encode())
        self.formats[name] = (mtype, fmt)

    def rec(self, name: str, *values) -> None:
        mtype, fmt = self.formats[name]
        pf = "<" + "".join("64s" if c == "Z" else c for c in fmt)
        vals = [v.encode() if isinstance(v, str) else v for v in values]
        self.out += b"\xa3\x95" + bytes((mtype,)) + struct.pack(pf, *vals)

    def write(self, path) -> None:
        with open(path, "wb") as f:
            f.write(bytes(self.out))
