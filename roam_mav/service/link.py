"""The MAVLink link of the service: connection, ids, signing, tlog, one receive path, filtering.

* ``MAVLINK20=1`` is set before pymavlink is imported (else the MAVLink 1 module loads).
* Any pymavlink connection string works (udpin/udpout/tcp/tcpin/serial). Receiving reads the
  raw bytes with ``conn.recv()`` and parses them with ``mav.parse_buffer`` (robust parsing:
  garbage becomes BAD_DATA, never an exception): no ``recv_match`` and no type filters.
  The wall time at which the bytes were read is returned with the messages, for the latency
  measurement.
* Accepted: messages from the configured autopilot system/component only; everything else
  (other systems or components, BAD_DATA, unsigned frames when signing is required) is
  dropped and counted in :attr:`Link.counters`.
* Signing (MAVLink 2): a 32-byte key from a file (raw 32 bytes or 64 hex digits) whose mode
  must not give group or others any access, or SHA-256(passphrase) as MAVProxy derives it.
  Outgoing messages are signed; unsigned incoming ones are accepted unless ``require_signed``.
* The tlog: every packet sent (through the send callback) and every packet received (good or
  foreign, as it came off the wire) goes to the current :class:`roam_mav.tlog.TlogWriter`.
"""

from __future__ import annotations

import logging
import os
import select
import struct
import time
from collections import Counter

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from ..mavwire import split_frames  # noqa: E402
from .config import LinkConfig, SigningConfig  # noqa: E402
from .keys import load_signing_key  # noqa: E402,F401 (its home is .keys; importable here)

mavlink = mavutil.mavlink
log = logging.getLogger("roam_mav.service")
if mavlink.WIRE_PROTOCOL_VERSION != "2.0":  # pymavlink was imported before MAVLINK20=1 was set
    raise ImportError("pymavlink.mavutil was imported without MAVLINK20=1: its MAVLink 1 module "
                      "lacks the extension fields; set MAVLINK20=1 before importing pymavlink")

# MAVLink 2 signing epoch: 2015-01-01T00:00:00Z, in 10 us units
SIGNING_EPOCH_S = 1420070400


try:
    from pymavlink.generator.mavcrc import mcrf4xx as _crc  # fastcrc's C function
except ImportError:  # pragma: no cover
    _crc = None

_NVF = struct.Struct("<If10s")
_DBG = struct.Struct("<Qfff10s")
_SAT = struct.Struct("<I4fffffBBB")
_HDR = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")


class FastPacker:
    """NAMED_VALUE_FLOAT and DEBUG_VECT frames built with struct and the C CRC, byte for byte
    what pymavlink's MAVLink 2 pack gives (pinned by a test), at a fraction of its cost: the
    service sends ten of them per control step. Not for signed links (pymavlink signs)."""

    def __init__(self, mav):
        self.mav = mav

    def _frame(self, msgid: int, crc_extra: int, payload: bytes) -> bytes:
        mav = self.mav
        payload = payload.rstrip(b"\0") or b"\0"  # MAVLink 2 trims trailing zeros
        seq = mav.seq
        mav.seq = (seq + 1) % 256
        mav.total_packets_sent += 1
        hdr = _HDR.pack(0xFD, len(payload), 0, 0, seq, mav.srcSystem, mav.srcComponent,
                        msgid & 0xFFFF, msgid >> 16)
        body = hdr[1:] + payload
        crc = _crc(body + bytes((crc_extra,)))
        return hdr[:1] + body + struct.pack("<H", crc)

    def named_value_float(self, t_ms: int, name: bytes, value: float) -> bytes:
        return self._frame(251, 170, _NVF.pack(t_ms, value, name))

    def debug_vect(self, name: bytes, t_us: int, x: float, y: float, z: float) -> bytes:
        return self._frame(250, 49, _DBG.pack(t_us, x, y, z, name))

    def set_attitude_target(self, t_ms: int, target_system: int, target_component: int,
                            type_mask: int, q, roll_rate: float, pitch_rate: float,
                            yaw_rate: float, thrust: float) -> bytes:
        return self._frame(82, 49, _SAT.pack(t_ms, *q, roll_rate, pitch_rate, yaw_rate, thrust,
                                             target_system, target_component, type_mask))


class StateMsg:
    """ATTITUDE or LOCAL_POSITION_NED decoded by :func:`decode_state_frame`: the fields the
    service reads, under pymavlink's names, and ``get_type()``."""

    __slots__ = ("_type", "time_boot_ms", "x", "y", "z", "vx", "vy", "vz", "roll", "pitch",
                 "yaw", "rollspeed", "pitchspeed", "yawspeed")

    def get_type(self) -> str:
        return self._type


# msgid: (name, crc_extra, payload length, field names after time_boot_ms)
_STATE_FRAMES = {
    30: ("ATTITUDE", 39, 28, ("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed")),
    32: ("LOCAL_POSITION_NED", 185, 28, ("x", "y", "z", "vx", "vy", "vz")),
}
_STATE_BODY = struct.Struct("<Iffffff")


def decode_state_frame(frame: bytes) -> StateMsg | None:
    """An unsigned MAVLink 2 ATTITUDE or LOCAL_POSITION_NED frame decoded with struct and the
    C CRC, as pymavlink decodes it (trailing zeros restored; pinned by a test) at a fraction
    of the cost. None for any other frame, a bad CRC or a signed frame: the caller then hands
    the frame to pymavlink, which judges it."""
    if len(frame) < 12 or frame[0] != 0xFD or frame[2] != 0:
        return None
    msgid = frame[7] | frame[8] << 8 | frame[9] << 16
    spec = _STATE_FRAMES.get(msgid)
    n = frame[1]
    if spec is None or len(frame) != 12 + n or n > spec[2] or n == 0:
        return None
    if _CRC.unpack_from(frame, 10 + n)[0] != _crc(frame[1:10 + n] + bytes((spec[1],))):
        return None
    payload = frame[10:10 + n]
    if n < spec[2]:
        payload += bytes(spec[2] - n)
    vals = _STATE_BODY.unpack(payload)
    m = StateMsg()
    m._type = spec[0]
    m.time_boot_ms = vals[0]
    for name, v in zip(spec[3], vals[1:], strict=True):
        setattr(m, name, v)
    return m


# the messages the service acts on: HEARTBEAT, ATTITUDE, LOCAL_POSITION_NED, COMMAND_ACK, ODOMETRY
USED_IDS = frozenset((0, 30, 32, 77, 331))


class Link:
    """One MAVLink connection to the autopilot, as ``link.system_id/component_id``."""

    def __init__(self, cfg: LinkConfig, signing: SigningConfig, key: bytes | None = None,
                 connect: str | None = None):
        self.cfg = cfg
        self.url = connect or cfg.connect
        kwargs = {}
        if not self.url.startswith(("udp", "tcp")) and "," not in self.url:
            kwargs["baud"] = cfg.baud
        self.conn = mavutil.mavlink_connection(self.url, source_system=cfg.system_id,
                                               source_component=cfg.component_id,
                                               autoreconnect=True, **kwargs)
        self.mav = self.conn.mav
        self.mav.robust_parsing = True
        # UDP: every datagram holds whole frames; a partial frame at the end of one (garbage
        # that looked like a header) must not swallow the start of the next datagram
        self.datagrams = self.url.startswith(("udp", "udpin", "udpout", "udpbcast"))
        self.ap_sys = cfg.autopilot_system
        self.ap_comp = cfg.autopilot_component
        self.counters: Counter = Counter()
        self.tlog = None
        self.last_rx_cpu = 0.0
        self.signing = key is not None
        self.require_signed = bool(signing.require_signed)
        if key is not None:
            self._badsig_seen = 0
            self.conn.setup_signing(key, sign_outgoing=True,
                                   allow_unsigned_callback=self._allow_unsigned,
                                   initial_timestamp=self._signing_now(), link_id=signing.link_id)
        self.mav.set_send_callback(self._on_send)
        self.fast = FastPacker(self.mav) if (key is None and _crc is not None) else None

    # -- batching -----------------------------------------------------------------------------
    def begin_batch(self) -> None:
        """Messages sent until :meth:`end_batch` go out as one write (one UDP datagram of whole
        frames): one system call instead of one per message. Each is still logged alone."""
        self._batch = []
        self.mav.file = self

    def write(self, buf) -> None:  # the mav's file while batching
        self._batch.append(bytes(buf))

    def send_frame(self, frame: bytes) -> None:
        """A frame from :class:`FastPacker`: logged, then batched or written."""
        self.counters["sent"] += 1
        if self.mav.file is self:
            self._batch.append(frame)
        else:
            self.conn.write(frame)  # out first, logged right after (the tlog is buffered)
        if self.tlog is not None:
            self.tlog.write(frame)

    def end_batch(self) -> None:
        self.mav.file = self.conn
        if self._batch:
            data = b"".join(self._batch)
            self._batch = []
            if self.datagrams and len(data) > 65000:
                raise ValueError("batch too large for one datagram")
            self.conn.write(data)

    # -- logging ------------------------------------------------------------------------------
    def set_tlog(self, writer) -> None:
        self.tlog = writer

    def _on_send(self, msg, *args, **kwargs):
        self.counters["sent"] += 1
        w = self.tlog
        if w is not None:
            w.write(msg.get_msgbuf())

    # -- signing ------------------------------------------------------------------------------
    @staticmethod
    def _signing_now() -> int:
        return int((time.time() - SIGNING_EPOCH_S) * 100_000)

    def _allow_unsigned(self, mav, msgId) -> bool:
        # pymavlink asks this callback for unsigned frames *and* for frames whose signature
        # is wrong; a wrong signature is never accepted.
        bad = mav.signing.badsig_count
        if bad != self._badsig_seen:
            self._badsig_seen = bad
            self.counters["bad_signature"] += 1
            return False
        if not self.require_signed:
            return True
        self.counters["unsigned_dropped"] += 1
        return False

    # -- receive ------------------------------------------------------------------------------
    def fileno(self):
        return getattr(self.conn, "fd", None)

    def wait(self, timeout_s: float) -> None:
        """Block until bytes may be readable or the timeout passes."""
        fd = self.fileno()
        if fd is None:
            time.sleep(min(timeout_s, 0.001))
            return
        try:
            select.select([fd], [], [], max(0.0, timeout_s))
        except (OSError, ValueError):
            time.sleep(min(timeout_s, 0.01))

    def read(self) -> tuple[list, float] | None:
        """One chunk of bytes off the link (one datagram for UDP), parsed: (messages accepted
        from the autopilot, perf_counter time the bytes were read), or None when nothing was
        waiting. Everything received is logged; rejected messages are counted."""
        try:
            data = self.conn.recv()
        except OSError as e:
            self.counters["read_errors"] += 1
            log.debug("read error: %s", e)
            return None
        if not data:
            return None
        t_rx = time.perf_counter()
        self.last_rx_cpu = time.thread_time()  # CPU time of this thread, for the CPU latency
        self.counters["bytes_in"] += len(data)
        if self.datagrams:
            frames = split_frames(data)
            if frames is not None:
                return self._read_frames(data, frames), t_rx
        return self._parse(data), t_rx

    def _read_frames(self, data: bytes, frames) -> list:
        """Fast path for a datagram of whole frames: a frame from anyone but the autopilot, or
        of a type the service does not use, is logged as it came and not decoded (pymavlink's
        decode is most of the receive cost); the rest is decoded (CRC, signature) one by one."""
        w = self.tlog
        out = []
        c = self.counters
        fast = self.fast is not None  # an unsigned link: the state frames decoded directly
        for off, size, msgid, sysid, compid in frames:
            if sysid != self.ap_sys or compid != self.ap_comp:
                c["foreign"] += 1
                if w is not None:
                    w.write(data[off:off + size])
                continue
            if msgid not in USED_IDS:
                c["unused"] += 1
                if w is not None:
                    w.write(data[off:off + size])
                continue
            frame = data[off:off + size]
            if fast and msgid in _STATE_FRAMES:
                m = decode_state_frame(frame)
                if m is not None:
                    if w is not None:
                        w.write(frame)
                    c["accepted"] += 1
                    out.append(m)
                    continue
            out.extend(self._parse(frame))
        return out

    def _parse(self, data: bytes) -> list:
        mav = self.mav
        msgs = mav.parse_buffer(data)
        if self.datagrams and mav.buf_len() > 0:
            self.counters["bad_data"] += 1
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = mavlink.HEADER_LEN_V1 + 2
            mav.have_prefix_error = False
        if not msgs:
            return []
        accepted = []
        w = self.tlog
        for m in msgs:
            mid = m.get_msgId()
            if mid < 0:  # BAD_DATA: garbage, bad CRC, bad or missing signature
                self.counters["bad_data"] += 1
                continue
            if w is not None:
                w.write(m.get_msgbuf())
            hdr = m.get_header()
            if hdr.srcSystem != self.ap_sys or hdr.srcComponent != self.ap_comp:
                self.counters["foreign"] += 1
                continue
            self.counters["accepted"] += 1
            accepted.append(m)
        return accepted

    def close(self) -> None:
        try:
            self.conn.close()
        except OSError:
            pass
