"""One-pass, damage-tolerant tlog record scanner.

A tlog is a sequence of records ``[8-byte big-endian us since epoch][MAVLink v1 or v2 frame]``.
pymavlink's reader resynchronises silently; this scanner walks the records itself so that it
can say exactly which bytes it had to skip and why, and so that it only pays for decoding the
message ids the analysis wants:

* every frame of a message id the dialect knows is CRC-checked (CRC-16/MCRF4XX over the header
  and payload plus the message's CRC_EXTRA, with pymavlink's own fastcrc function); a frame of
  an id the dialect does not know (below 65536) is accepted when the next record starts where
  it should;
* on a bad record the scanner skips forward to the next position holding a magic byte whose
  frame checks out (and whose timestamp is within 3 days of the last good one), and reports
  the skipped span as ``Skip(offset, length, reason)``;
* a frame that checks out but whose timestamp jumps by more than 10 minutes while the next
  record's does not is a damaged timestamp: the record is kept with the previous timestamp and
  reported in ``ScanReport.timestamp_repairs``;
* payloads of MAVLink 2 frames (trailing zeros trimmed) are zero-padded to the full length
  before they are handed to a handler, so handlers can ``struct.unpack`` them directly; a
  payload longer than our dialect's (extension fields of a newer one) is cut to our length.

The file is read in 1 MiB chunks; nothing but the handlers' own arrays grows with the file.
"""

from __future__ import annotations

import os
import struct
from array import array
from dataclasses import dataclass, field

from pymavlink import mavutil

from roam_mav.mavwire import CRC_EXTRA, MAGIC_V1, MAGIC_V2, PAYLOAD_LEN
from roam_mav.mavwire import crc16 as _fast_crc

_ml = mavutil.mavlink

MAX_RECORD = 8 + 10 + 255 + 2 + 13
CHUNK = 1 << 20
TS_JUMP_US = 600 * 1_000_000  # a timestamp jump this large is suspicious
TS_RESYNC_WINDOW_US = 3 * 86400 * 1_000_000  # resync candidates must be this close in time
MAX_SKIPS_LISTED = 1000
MAX_UNKNOWN_ID = 0xFFFF  # ids beyond 16 bits are unassigned: such a frame is damaged


class TlogError(ValueError):
    """The file is not a tlog (or is empty); the message says what was found where."""


@dataclass
class Skip:
    offset: int
    length: int
    reason: str

    def to_dict(self) -> dict:
        return {"offset": self.offset, "length": self.length, "reason": self.reason}


@dataclass
class ScanReport:
    path: str
    file_bytes: int = 0
    records: int = 0
    good_bytes: int = 0
    skipped: list[Skip] = field(default_factory=list)
    skipped_regions: int = 0  # may exceed len(skipped) (list is capped)
    skipped_bytes: int = 0
    timestamp_repairs: list[dict] = field(default_factory=list)   # capped, like skipped
    timestamp_repairs_count: int = 0
    unknown_ids: dict[int, int] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    first_t_us: int | None = None
    collected: dict = field(default_factory=dict)   # msgid -> Collected
    last_t_us: int | None = None
    named_counts: dict[str, int] = field(default_factory=dict)  # other formats: topic/message -> n
    boot_clock: bool = False  # times on the vehicle's boot clock (ULog, DataFlash), not the epoch

    def message_counts(self) -> dict[str, int]:
        if self.named_counts:
            return dict(sorted(self.named_counts.items()))
        out = {}
        for mid, n in sorted(self.counts.items()):
            cls = _ml.mavlink_map.get(mid)
            out[cls.msgname if cls is not None else f"MSGID_{mid}"] = n
        return out


_EXTRA = {mid: bytes((x,)) for mid, x in CRC_EXTRA.items()}
_FLEN = PAYLOAD_LEN


def _sniff(head: bytes) -> str:
    if not head:
        return "the file is empty"
    if head[:2] == b"\xa3\x95":
        return "it starts like an ArduPilot DataFlash (.bin) log, not a tlog"
    if head[:1] in (b"\xfe", b"\xfd"):
        return "it starts with a MAVLink magic byte: a raw MAVLink stream without tlog timestamps?"
    if head[:4] == b"\x89PNG" or head[:5] == b"%PDF-" or head[:2] == b"PK":
        return "it is an image/document/archive"
    if not head.strip(b"\x00"):
        return f"its first {len(head)} bytes are all zero: a file allocated but never written?"
    try:
        t = head[:256].decode("utf-8")
    except UnicodeDecodeError:
        t = None
    if t is not None and all(c.isprintable() or c in "\t\r\n" for c in t):
        return "it is text"
    return "no record of 8-byte timestamp + MAVLink frame found"


def _frame_at(buf: bytes, i: int) -> bool:
    """A CRC-valid MAVLink frame (of a known id) starts at buf[i]?"""
    if len(buf) - i < 8 or buf[i] not in (MAGIC_V1, MAGIC_V2):
        return False
    plen = buf[i + 1]
    if buf[i] == MAGIC_V2:
        mid, p0 = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16), i + 10
    else:
        mid, p0 = buf[i + 5], i + 6
    ex = _EXTRA.get(mid)
    pend = p0 + plen
    if ex is None or pend + 2 > len(buf):
        return False
    return _fast_crc(ex, _fast_crc(buf[i + 1:pend])) == (buf[pend] | (buf[pend + 1] << 8))


class Collected:
    """The records of one message id gathered by :func:`scan` ``collect``: the payloads
    (zero-padded to the full length) back to back, their log times (us) and sources."""

    __slots__ = ("msgid", "size", "payloads", "t_us", "src")

    def __init__(self, msgid: int):
        self.msgid = msgid
        self.size = _FLEN[msgid]
        self.payloads = bytearray()
        self.t_us = array("q")
        self.src = array("H")

    def __len__(self) -> int:
        return len(self.t_us)


def scan(path, handlers: dict | None = None, progress=None, report: ScanReport | None = None,
         collect=()) -> ScanReport:
    """Walk every record of ``path`` once.

    ``handlers[msgid](t_us, src, payload)`` is called for the ids it names (``src`` is
    ``sysid << 8 | compid``; ``payload`` is zero-padded to the message's full length); the
    records of the ids in ``collect`` are gathered in ``report.collected[msgid]``
    (:class:`Collected`, the fast path: no Python call per record, decode them afterwards with
    numpy). ``progress`` is a callable taking the number of bytes consumed, or None.
    Raises :class:`TlogError` when not a single valid record is found.
    """
    rep = report or ScanReport(path=str(path))
    handlers = handlers or {}
    col = {}
    for mid in collect:
        c = rep.collected.setdefault(mid, Collected(mid))
        col[mid] = (c.payloads.extend, c.t_us.append, c.src.append, c.size)
    col_of = col.get
    zeros = [bytes(k) for k in range(256)]
    file_bytes = os.path.getsize(path)
    rep.file_bytes = file_bytes
    extra_of = _EXTRA.get
    flen_of = _FLEN.get
    handler_of = handlers.get
    counts = rep.counts
    ts_unpack = struct.Struct(">Q").unpack_from
    crc = _fast_crc

    last_t = None
    bad_start = None  # file offset where the current damaged span began
    bad_reason = ""
    records = 0
    good_bytes = 0
    head = b""

    def close_bad(end_off):
        nonlocal bad_start
        rep.skipped_regions += 1
        rep.skipped_bytes += end_off - bad_start
        if len(rep.skipped) < MAX_SKIPS_LISTED:
            rep.skipped.append(Skip(bad_start, end_off - bad_start, bad_reason))
        bad_start = None

    with open(path, "rb") as f:
        buf = f.read(CHUNK)
        head = buf[:512]
        if progress is not None:
            progress(len(buf))
        base = 0  # file offset of buf[0]
        eof = len(buf) < CHUNK
        i = 0
        while True:
            n = len(buf)
            if not eof and n - i < MAX_RECORD:
                more = f.read(CHUNK)
                if progress is not None:
                    progress(len(more))
                if len(more) < CHUNK:
                    eof = True
                buf = buf[i:] + more
                base += i
                i = 0
                continue
            if i >= n:
                break
            # ---- try to parse one record at i ------------------------------------------
            reason = None
            if n - i < 16:
                reason = "truncated record at end of file"
            else:
                m = buf[i + 8]
                if m == MAGIC_V2 and n - i < 20:
                    reason = "truncated record at end of file"
                elif m == MAGIC_V2:
                    plen = buf[i + 9]
                    inc = buf[i + 10]
                    mid = buf[i + 15] | (buf[i + 16] << 8) | (buf[i + 17] << 16)
                    p0 = i + 18
                    so = i + 13
                    end = p0 + plen + 2 + (13 if inc & 1 else 0)
                    if inc & 0xFE:
                        reason = f"unsupported MAVLink 2 incompat flags 0x{inc:02x}"
                elif m == MAGIC_V1:
                    plen = buf[i + 9]
                    mid = buf[i + 13]
                    p0 = i + 14
                    so = i + 11
                    end = p0 + plen + 2
                else:
                    reason = f"no MAVLink magic after the timestamp (0x{m:02x})"
                if reason is None:
                    pend = p0 + plen
                    if end > n:
                        reason = "truncated record at end of file"
                    else:
                        ex = extra_of(mid)
                        if ex is not None:
                            if crc(ex, crc(buf[i + 9 : pend])) != (buf[pend] | (buf[pend + 1] << 8)):
                                reason = f"bad CRC (msgid {mid})"
                        elif bad_start is not None:
                            reason = f"unknown msgid {mid} while resynchronising"
                        elif mid > MAX_UNKNOWN_ID:
                            reason = f"implausible msgid {mid}"
                        elif not (end == n or (end + 8 < n and buf[end + 8] in (MAGIC_V1, MAGIC_V2))):
                            reason = f"unknown msgid {mid} not followed by a record"
            if reason is None:
                t = ts_unpack(buf, i)[0]
                if last_t is not None and abs(t - last_t) > TS_JUMP_US:
                    if bad_start is not None and abs(t - last_t) > TS_RESYNC_WINDOW_US:
                        reason = "implausible timestamp while resynchronising"
                    elif end + 8 <= n:
                        t_next = ts_unpack(buf, end)[0]
                        if abs(t_next - t) > TS_JUMP_US:  # an outlier, not a clock jump
                            rep.timestamp_repairs_count += 1
                            if len(rep.timestamp_repairs) < MAX_SKIPS_LISTED:
                                rep.timestamp_repairs.append({"offset": base + i, "t_us": t})
                            t = last_t
            if reason is not None:
                if records == 0 and base + i == 0 and _frame_at(buf, 0):
                    raise TlogError(f"{path}: not a tlog: it starts with a MAVLink frame at offset 0, "
                                    "a raw MAVLink stream without tlog timestamps")
                # ---- damaged: start or continue a skipped span, look for the next magic --
                if bad_start is None:
                    bad_start = base + i
                    bad_reason = reason
                a = buf.find(b"\xfd", i + 9)
                b = buf.find(b"\xfe", i + 9)
                k = a if b < 0 else (b if a < 0 else min(a, b))
                if k < 0:
                    if eof:
                        close_bad(base + n)
                        break
                    i = max(i + 1, n - 8)
                    continue
                i = k - 8
                continue
            # ---- good record ---------------------------------------------------------------
            if bad_start is not None:
                close_bad(base + i)
            last_t = t
            if rep.first_t_us is None:
                rep.first_t_us = t
            records += 1
            good_bytes += end - i
            counts[mid] = counts.get(mid, 0) + 1
            c = col_of(mid)
            if c is not None:
                pe, ta, sa, fl = c
                if plen == fl:
                    pe(buf[p0:pend])
                elif plen < fl:
                    pe(buf[p0:pend])
                    pe(zeros[fl - plen])
                else:  # a newer dialect's extension fields: ours are the first fl bytes
                    pe(buf[p0 : p0 + fl])
                ta(t)
                sa((buf[so] << 8) | buf[so + 1])
                i = end
                continue
            h = handler_of(mid)
            if h is not None:
                fl = flen_of(mid)
                payload = buf[p0 : p0 + min(plen, fl)]
                if plen < fl:
                    payload += bytes(fl - plen)
                h(t, (buf[so] << 8) | buf[so + 1], payload)
            i = end
    rep.records += records
    rep.good_bytes += good_bytes
    rep.last_t_us = last_t
    for mid in list(counts):
        if mid not in _EXTRA:
            rep.unknown_ids[mid] = counts[mid]
    if records == 0:
        raise TlogError(
            f"{path}: not a tlog ({_sniff(head)}); {file_bytes} bytes, "
            f"no valid record from offset 0 to {file_bytes}"
        )
    return rep
