"""The MAVLink 2 signing key: ``signing.key_file`` (32 raw bytes or 64 hex digits) or
``signing.passphrase`` (SHA-256, as MAVProxy derives it).

Every way a key file can be wrong is a :class:`ConfigError` naming ``signing.key_file``, the
file and the fault, never a traceback or a hang: a missing file, a directory, a FIFO, device or
socket (refused from ``stat`` before any open, and opened non-blocking so that a FIFO swapped
in between cannot block either), a file the service's user may not read, a mode that lets
group or others in, an empty file, a wrong length, 64 characters that are not all hex (the
position of the first bad one is named; the key itself is never printed), and an all-zero key.
"""

from __future__ import annotations

import hashlib
import os
import stat
from pathlib import Path

from ..configio import ConfigError, current_user

KEY = "signing.key_file"
MAX_KEY_FILE_BYTES = 4096
_HEX = frozenset(b"0123456789abcdefABCDEF")


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISSOCK, "a socket"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device")):
        if test(mode):
            return name
    return "not a regular file"


def load_signing_key(cfg, source: str | None = None, base: Path | None = None) -> bytes | None:
    """The 32-byte signing key of ``cfg`` (a SigningConfig), or None when signing is off.
    A relative ``key_file`` is relative to ``base``; ``source`` (the config file) goes into the
    error messages."""
    if cfg.passphrase:
        return hashlib.sha256(cfg.passphrase.encode("utf-8")).digest()
    if not cfg.key_file:
        return None
    p = Path(cfg.key_file).expanduser()
    if not p.is_absolute() and base is not None:
        p = base / p
    return read_key_file(p, source)


def read_key_file(p: Path, source: str | None = None) -> bytes:
    """Read and check the key file ``p``; see the module's doc for what is refused."""

    def err(msg: str) -> ConfigError:
        return ConfigError(KEY, f"{p}: {msg}", source)

    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise err("no such file") from None
    except OSError as e:
        raise err(f"cannot read it: {e.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise err(f"is {_kind(st.st_mode)}, not a key file (a regular file)")
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise err(f"has mode {stat.S_IMODE(st.st_mode):04o}: group and others must have no access "
                  "(chmod 600)")
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY | getattr(os, "O_CLOEXEC", 0))
    except PermissionError as e:
        raise err(f"cannot read it: {e.strerror} (the service runs as user {current_user()}; the file "
                  f"has mode {stat.S_IMODE(st.st_mode):04o}, owner uid {st.st_uid})") from None
    except OSError as e:
        raise err(f"cannot read it: {e.strerror}") from None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):  # replaced between stat and open
            raise err("is not a regular file")
        chunks = []
        n = 0
        while n <= MAX_KEY_FILE_BYTES:
            b = os.read(fd, MAX_KEY_FILE_BYTES + 1 - n)
            if not b:
                break
            chunks.append(b)
            n += len(b)
    except OSError as e:
        raise err(f"cannot read it: {e.strerror}") from None
    finally:
        os.close(fd)
    return parse_key(b"".join(chunks), err)


def parse_key(data: bytes, err) -> bytes:
    """32 raw bytes, or 64 hex digits with white space around them; ``err(message)`` makes the
    exception raised."""
    if not data:
        raise err("is empty: expected 32 raw bytes or 64 hex digits")
    if len(data) > MAX_KEY_FILE_BYTES:
        raise err(f"is over {MAX_KEY_FILE_BYTES} bytes: not a key file (expected 32 raw bytes or "
                  "64 hex digits)")
    text = data.strip()
    if len(data) == 32 and not all(c in _HEX for c in data):
        key = data
    elif len(text) == 64:
        for i, c in enumerate(text):
            if c not in _HEX:
                shown = repr(chr(c)) if 0x21 <= c < 0x7F else f"byte 0x{c:02x}"
                raise err(f"has 64 characters but they are not all hex digits: character {i + 1} "
                          f"({shown}) is not 0-9 or a-f")
        key = bytes.fromhex(text.decode("ascii"))
    elif text and all(c in _HEX for c in text):
        raise err(f"has {len(text)} hex digits, expected 64 (or 32 raw bytes)")
    else:
        raise err(f"expected 32 raw bytes or 64 hex digits, got {len(data)} bytes")
    if key == bytes(32):
        raise err("the key is all zeros: not a key (a file created but never written?)")
    return key
