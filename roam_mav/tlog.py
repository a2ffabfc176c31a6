"""Our own tlog writer: every MAVLink packet sent and received, with its time.

pymavlink's ``setup_logfile`` writes nothing on UDP links and never logs what we send, so the
service logs through this module instead.

Format (the one MAVProxy, QGroundControl and pymavlink's ``mavlink_connection(path)`` read):
each record is an 8-byte big-endian count of microseconds since the Unix epoch followed by the
raw MAVLink packet bytes (``msg.get_msgbuf()``, v1 or v2, signature included if signed).

The writer sits on the control path, so ``write`` only appends to an in-memory buffer (under a
lock: the send callback and the receive loop may be on different threads); the buffer goes to
the file when ``flush_interval_s`` (the service: ``logging.tlog_flush_s``, 0.1 s) has
passed since the last flush, when it grows past ``buffer_bytes``, on
``flush()`` and on ``close()``. A disk error never propagates into the control loop: the writer
remembers it in ``.error``, warns once and stops logging (``raise_errors=True`` to raise).

Files: ``{prefix}_{YYYYmmddTHHMMSSZ}_{NNN}.tlog`` in ``log_dir``, created with O_EXCL so an
existing file is never overwritten (the counter moves on instead). When a file would exceed
``max_bytes`` the writer continues in the next counter's file; a record is never split.
"""

from __future__ import annotations

import logging
import os
import struct
import threading
import time
from pathlib import Path

log = logging.getLogger(__name__)

_TS = struct.Struct(">Q")


class TlogWriter:
    """Buffered, rotating tlog writer. ``.path`` is the current file, ``.paths`` all files."""

    def __init__(self, log_dir, prefix: str = "flight", max_bytes: int | None = 256 * 1024 * 1024,
                 flush_interval_s: float = 0.5, buffer_bytes: int = 1 << 20,
                 raise_errors: bool = False):
        if max_bytes is not None and max_bytes <= 0:
            raise ValueError(f"max_bytes must be positive or None, got {max_bytes}")
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.prefix = prefix
        self.max_bytes = max_bytes
        self.flush_interval_s = float(flush_interval_s)
        self.buffer_bytes = int(buffer_bytes)
        self.raise_errors = raise_errors
        self.stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        self.paths: list[Path] = []
        self.path: Path | None = None
        self.error: OSError | None = None
        self.records = 0
        self._lock = threading.Lock()
        self._buf = bytearray()
        self._fd: int | None = None
        self._file_bytes = 0  # bytes in the current file, flushed or buffered
        self._counter = 0
        self._last_flush = time.monotonic()
        self._closed = False
        self._open_next()

    # -- files ---------------------------------------------------------------------------
    def _open_next(self) -> None:
        flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
        while True:
            p = self.log_dir / f"{self.prefix}_{self.stamp}_{self._counter:03d}.tlog"
            self._counter += 1
            try:
                fd = os.open(p, flags, 0o644)
            except FileExistsError:
                continue
            break
        self._fd = fd
        self.path = p
        self.paths.append(p)
        self._file_bytes = 0

    def _drain(self) -> None:
        """Write the buffer to the current file (caller holds the lock)."""
        if self._buf and self._fd is not None:
            view = memoryview(self._buf)
            try:
                while view:
                    n = os.write(self._fd, view)
                    view = view[n:]
            finally:
                view.release()
            self._buf.clear()
        self._last_flush = time.monotonic()

    def _fail(self, e: OSError) -> None:
        self.error = e
        self._buf.clear()
        log.warning("tlog: logging to %s stopped: %s", self.path, e)
        if self.raise_errors:
            raise e

    # -- API -------------------------------------------------------------------------------
    def write(self, msgbuf: bytes, t_us: int | None = None) -> None:
        """Log one packet; ``t_us`` = microseconds since the Unix epoch (default: now)."""
        if t_us is None:
            t_us = time.time_ns() // 1000
        n = 8 + len(msgbuf)
        with self._lock:
            if self._closed or self.error is not None:
                return
            try:
                if self.max_bytes is not None and self._file_bytes and self._file_bytes + n > self.max_bytes:
                    self._drain()
                    os.close(self._fd)
                    self._fd = None
                    self._open_next()
                self._buf += _TS.pack(t_us)
                self._buf += msgbuf
                self._file_bytes += n
                self.records += 1
                if (len(self._buf) >= self.buffer_bytes
                        or time.monotonic() - self._last_flush >= self.flush_interval_s):
                    self._drain()
            except OSError as e:
                self._fail(e)

    def flush_if_due(self) -> None:
        """Flush when ``flush_interval_s`` has passed since the last flush (called from the
        service's periodic work, so that records do not wait for the next write)."""
        if self._buf and time.monotonic() - self._last_flush >= self.flush_interval_s:
            self.flush()

    def flush(self) -> None:
        with self._lock:
            if self.error is None and not self._closed:
                try:
                    self._drain()
                except OSError as e:
                    self._fail(e)

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            try:
                if self.error is None:
                    self._drain()
            except OSError as e:
                self._fail(e)
            finally:
                self._closed = True
                if self._fd is not None:
                    os.close(self._fd)
                    self._fd = None

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:  # interpreter shutdown
            pass
