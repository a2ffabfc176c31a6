"""MAVLink 2 message signing, one implementation for the service and the SITL (no pymavlink
state: pymavlink's own check stores a frame's timestamp before it checks the HMAC, so one
forged frame with a wrong signature and a future timestamp locks a stream out).

A signed MAVLink 2 frame is ``header(10) payload(n) crc(2) link_id(1) timestamp(6) sig(6)``
with bit 0 of the header's incompat flags set; ``sig`` is the first 6 bytes of
SHA-256(key + every byte of the frame before it), the timestamp counts 10 us since
2015-01-01T00:00:00Z (little endian).

:class:`Verifier` checks, in this order and touching no state before the HMAC matched:

1. the frame is a whole signed MAVLink 2 frame (else ``MALFORMED``);
2. the HMAC, with :func:`hmac.compare_digest` (else ``BAD_SIGNATURE``);
3. the timestamp against its stream, (sysid, compid, link_id): strictly greater than the last
   accepted one of that stream; a stream's first frame no older than ``new_stream_window_s``
   (60 s, the MAVLink rule) before our clock (else ``OLD_TIMESTAMP``). Only then is the
   stream's timestamp moved.

:class:`Signer` signs outgoing frames with a strictly increasing timestamp (the wall clock, or
one more than the last one used when the clock has not moved on or went back). A reserve
callback lets the owner persist a timestamp ahead of the ones in use, so that a restart,
even after a crash, starts above anything sent before.

:class:`TimestampStore` persists both (the last accepted timestamp per stream and our
outgoing reserve) in a small JSON file, written atomically (a temporary file, then
``os.replace``). On load after an unclean stop each stream's floor is raised by
``restart_margin_s`` (the frames accepted after the last save); after a clean stop it is exact.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
import os
import time
from pathlib import Path

from .mavwire import CRC_EXTRA, MAGIC_V2, SIGNED, TRAILER, crc16, frame_header

log = logging.getLogger("roam_mav.mavsign")

EPOCH_S = 1420070400           # 2015-01-01T00:00:00Z
UNITS_PER_S = 100_000          # timestamp units: 10 us

OK = "ok"
UNSIGNED = "unsigned"
MALFORMED = "malformed_signed"
BAD_SIGNATURE = "bad_signature"
OLD_TIMESTAMP = "old_timestamp"


def now_timestamp(t: float | None = None) -> int:
    """The MAVLink signing timestamp of wall time ``t`` (default now)."""
    return int(((time.time() if t is None else t) - EPOCH_S) * UNITS_PER_S)


def frame_timestamp(frame: bytes) -> int:
    return int.from_bytes(frame[-12:-6], "little")


class Signer:
    """Signs outgoing MAVLink 2 frames with ``key`` as ``link_id``.

    ``timestamp``: the last timestamp used (a restart passes the persisted reserve).
    ``on_reserve(ts)``: called when a timestamp reaches ``reserved`` (the owner persists a new
    reserve ahead and sets :attr:`reserved`); None: no reserve."""

    def __init__(self, key: bytes, link_id: int = 0, timestamp: int = 0, crc_extra=CRC_EXTRA,
                 on_reserve=None):
        if len(key) != 32:
            raise ValueError("a MAVLink signing key has 32 bytes")
        self._h = hashlib.sha256(key)
        self.link_id = link_id
        self.timestamp = timestamp
        self.crc_extra = crc_extra   # {msgid: crc_extra}, for sign() of unsigned frames
        self.on_reserve = on_reserve
        self.reserved: int | None = None
        self.count = 0

    def next_timestamp(self) -> int:
        ts = now_timestamp()
        if ts <= self.timestamp:
            ts = self.timestamp + 1
        self.timestamp = ts
        if self.reserved is not None and ts >= self.reserved and self.on_reserve is not None:
            self.on_reserve(ts)
        return ts

    def append_signature(self, frame: bytes) -> bytes:
        """A MAVLink 2 frame whose header already has the signed flag and whose CRC was
        computed with it, with the signature trailer appended."""
        ts = self.next_timestamp()
        body = frame + bytes((self.link_id,)) + ts.to_bytes(6, "little")
        h = self._h.copy()
        h.update(body)
        self.count += 1
        return body + h.digest()[:6]

    def sign(self, frame: bytes) -> bytes:
        """An unsigned MAVLink 2 frame (as pymavlink packs it without a key) signed: the flag
        set, the CRC recomputed, the trailer appended. Signed frames pass unchanged; MAVLink 1
        frames cannot be signed (ValueError)."""
        if frame[0] != MAGIC_V2:
            raise ValueError("MAVLink 1 frames cannot be signed")
        if frame[2] & SIGNED:
            return frame
        n = frame[1]
        if len(frame) != 12 + n:
            raise ValueError("not one whole MAVLink 2 frame")
        msgid = frame_header(frame)[1]
        hdr = bytearray(frame[:10 + n])
        hdr[2] |= SIGNED
        crc = crc16(bytes(hdr[1:]) + bytes((self.crc_extra[msgid],)))
        return self.append_signature(bytes(hdr) + crc.to_bytes(2, "little"))


class Verifier:
    """Checks incoming signed frames (see the module's docstring for the order).

    ``streams``: {(sysid, compid, link_id): last accepted timestamp} to start from (a restart);
    ``clock()``: our timestamp now, the reference of a new stream's window;
    ``max_streams``: beyond this many streams a new one is refused (only holders of the key
    can create streams at all: the HMAC comes first)."""

    def __init__(self, key: bytes, streams: dict | None = None, new_stream_window_s: float = 60.0,
                 clock=now_timestamp, max_streams: int = 1024):
        if len(key) != 32:
            raise ValueError("a MAVLink signing key has 32 bytes")
        self._h = hashlib.sha256(key)
        self.streams: dict[tuple[int, int, int], int] = dict(streams or {})
        self.window = int(new_stream_window_s * UNITS_PER_S)
        self.clock = clock
        self.max_streams = max_streams
        self.changed = False     # a stream moved since the last save (persistence)
        self.new_stream = False  # a stream appeared since the last save: save it soon

    def hmac_ok(self, frame: bytes) -> bool:
        """Only the HMAC of a whole signed frame; no state is read or written."""
        h = self._h.copy()
        h.update(frame[:-6])
        return hmac.compare_digest(h.digest()[:6], frame[-6:])

    def check(self, frame: bytes) -> str:
        """``OK`` (the stream's timestamp is then moved to this frame's), or why not."""
        n = len(frame)
        if n < 12 + TRAILER or frame[0] != MAGIC_V2 or not frame[2] & SIGNED or n != 12 + frame[1] + TRAILER:
            return MALFORMED
        h = self._h.copy()
        h.update(frame[:-6])
        if not hmac.compare_digest(h.digest()[:6], frame[-6:]):
            return BAD_SIGNATURE
        # the key holder made this frame: now, and only now, its timestamp counts
        ts = int.from_bytes(frame[-12:-6], "little")
        key = (frame[5], frame[6], frame[-13])
        last = self.streams.get(key)
        if last is None:
            if ts + self.window < self.clock() or len(self.streams) >= self.max_streams:
                return OLD_TIMESTAMP
            self.new_stream = True
        elif ts <= last:
            return OLD_TIMESTAMP
        self.streams[key] = ts
        self.changed = True
        return OK


class TimestampStore:
    """The signing state file: last accepted timestamp per stream and our outgoing reserve.

    ``{"version": 1, "clean": bool, "saved_unix": float, "outgoing_reserved": int,
    "streams": [[sysid, compid, link_id, timestamp], ...]}``, mode 0600, replaced atomically."""

    VERSION = 1

    def __init__(self, path: str | os.PathLike, restart_margin_s: float = 2.5,
                 reserve_ahead_s: float = 10.0):
        self.path = Path(path)
        self.margin = int(restart_margin_s * UNITS_PER_S)
        self.ahead = int(reserve_ahead_s * UNITS_PER_S)

    def load(self) -> tuple[dict, int]:
        """(stream floors, the outgoing timestamp to start above); ({}, 0) without a file.
        After an unclean stop the stream floors are raised by the restart margin."""
        try:
            doc = json.loads(self.path.read_text())
        except FileNotFoundError:
            return {}, 0
        except (OSError, ValueError) as e:
            log.warning("signing timestamps %s unreadable (%s): starting without them", self.path, e)
            return {}, 0
        try:
            margin = 0 if doc.get("clean") else self.margin
            streams = {(int(s), int(c), int(lk)): int(ts) + margin for s, c, lk, ts in doc["streams"]}
            out = int(doc["outgoing_reserved"])
        except (KeyError, TypeError, ValueError) as e:
            log.warning("signing timestamps %s malformed (%s): starting without them", self.path, e)
            return {}, 0
        return streams, out

    def save(self, verifier: Verifier | None, signer: Signer | None, clean: bool = False) -> None:
        """Write the file (atomically); the signer's reserve moves ``reserve_ahead_s`` ahead
        of its timestamp (on a clean stop: the timestamp itself)."""
        out = 0
        if signer is not None:
            out = signer.timestamp if clean else max(signer.timestamp, now_timestamp()) + self.ahead
        doc = {"version": self.VERSION, "clean": clean, "saved_unix": time.time(),
               "outgoing_reserved": out,
               "streams": [[*k, ts] for k, ts in (verifier.streams.items() if verifier else ())]}
        data = json.dumps(doc, separators=(",", ":")).encode()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            os.write(fd, data)
            if clean:
                os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, self.path)
        if signer is not None:
            signer.reserved = out if not clean else None
        if verifier is not None:
            verifier.changed = verifier.new_stream = False
