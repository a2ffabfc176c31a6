"""MAVLink framing, CRC and the fast codec, in one place for the service, the SITL, signing
(:mod:`roam_mav.mavsign`) and the tlog reader (:mod:`roam_mav.analyze.reader`).

Frames (MAVLink 2 and 1)::

    v2: 0xFD len incompat compat seq sysid compid msgid(3, LE) payload(len) crc(2) [signature(13)]
    v1: 0xFE len seq sysid compid msgid payload(len) crc(2)

The CRC is CRC-16/MCRF4XX over every byte after the magic up to the payload's end, then the
message's CRC_EXTRA byte. MAVLink 2 trims trailing zero bytes of the payload; a receiver pads
them back to the message's length. Bit 0 of the incompat flags marks a signed frame: the
13-byte trailer (link id, timestamp, signature) follows the CRC.

The header walk (:func:`frame_header`, :func:`split_frames`) lets the receive paths skip
frames they do not act on without decoding them; :class:`FastPacker` and
:func:`decode_state_frame` build and read the few messages of the control loop with struct and
the C CRC (fastcrc) at a fraction of pymavlink's cost, byte for byte what pymavlink gives
(pinned by tests).
"""

from __future__ import annotations

import struct

from pymavlink import mavutil

if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":
    # roam_mav's package entry sets MAVLINK20 before any of its modules imports pymavlink
    raise ImportError("pymavlink.mavutil was imported before roam_mav, without MAVLINK20 in the "
                      "environment: its MAVLink 1 module lacks the extension fields; import "
                      "roam_mav first or set MAVLINK20=1")

try:  # fastcrc's C function, as pymavlink uses it (None when fastcrc is missing)
    from pymavlink.generator.mavcrc import mcrf4xx as _crc_c
except ImportError:  # pragma: no cover - an older pymavlink
    _crc_c = None

_ml = mavutil.mavlink

MAGIC_V1 = 0xFE
MAGIC_V2 = 0xFD
HEADER_V1 = 6                  # magic .. msgid
HEADER_V2 = 10
SIGNED = 0x01                  # MAVLINK_IFLAG_SIGNED, bit 0 of the incompat flags
TRAILER = 13                   # signature trailer: link id, 6-byte timestamp, 6-byte signature
FAST_CRC = _crc_c is not None  # the C CRC is there: the fast codec is worth using

# {msgid: CRC_EXTRA} and {msgid: full payload length} of the dialect pymavlink loaded ("all")
CRC_EXTRA: dict[int, int] = {mid: cls.crc_extra for mid, cls in _ml.mavlink_map.items()}
PAYLOAD_LEN: dict[int, int] = {mid: cls.unpacker.size for mid, cls in _ml.mavlink_map.items()}


def _crc_py(data: bytes, crc: int = 0xFFFF) -> int:
    for b in data:
        tmp = (b ^ crc) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = (crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)
    return crc


# crc16(data, crc=0xFFFF): CRC-16/MCRF4XX (X.25) as MAVLink uses it, in C when fastcrc is there
crc16 = _crc_c if _crc_c is not None else _crc_py


def is_signed(frame: bytes) -> bool:
    """A MAVLink 2 frame with the signed flag (its signature not checked)."""
    return len(frame) > 2 and frame[0] == MAGIC_V2 and bool(frame[2] & SIGNED)


def frame_header(data: bytes, i: int = 0):
    """(size, msgid, sysid, compid) of the frame whose header starts at ``data[i]``, from the
    header alone; None when no whole header of a v1/v2 frame is there (the frame's end may
    still lie beyond ``data``)."""
    n = len(data)
    if i + HEADER_V2 <= n and data[i] == MAGIC_V2:
        return (12 + data[i + 1] + (TRAILER if data[i + 2] & SIGNED else 0),
                data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16, data[i + 5], data[i + 6])
    if i + HEADER_V1 <= n and data[i] == MAGIC_V1:
        return 8 + data[i + 1], data[i + 5], data[i + 3], data[i + 4]
    return None


def split_frames(data: bytes):
    """(offset, size, msgid, sysid, compid) of each MAVLink frame in ``data`` when it is a
    sequence of whole v1/v2 frames (as a UDP datagram is), from the headers alone; None when it
    is not (garbage, a partial frame): then the caller parses it byte by byte."""
    out = []
    i = 0
    n = len(data)
    while i < n:
        h = frame_header(data, i)
        if h is None:
            return None
        out.append((i, *h))
        i += h[0]
    return out if i == n else None


# ---- the fast codec -------------------------------------------------------------------------
_NVF = struct.Struct("<If10s")
_DBG = struct.Struct("<Qfff10s")
_SAT = struct.Struct("<I4fffffBBB")
_HDR = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_ID_NVF, _ID_DBG, _ID_SAT = (_ml.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT, _ml.MAVLINK_MSG_ID_DEBUG_VECT,
                             _ml.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET)


class FastPacker:
    """NAMED_VALUE_FLOAT, DEBUG_VECT and SET_ATTITUDE_TARGET frames built with struct and the
    C CRC, byte for byte what pymavlink's MAVLink 2 pack gives (pinned by a test), at a
    fraction of its cost: the service sends ten of them per control step. ``mav``: the
    pymavlink MAVLink object whose sequence number and ids the frames take. With a
    :class:`roam_mav.mavsign.Signer` the frames are built signed (the flag in the header, then
    the trailer)."""

    def __init__(self, mav, signer=None):
        self.mav = mav
        self.signer = signer
        self.iflags = SIGNED if signer is not None else 0

    def _frame(self, msgid: int, payload: bytes) -> bytes:
        mav = self.mav
        payload = payload.rstrip(b"\0") or b"\0"  # MAVLink 2 trims trailing zeros
        seq = mav.seq
        mav.seq = (seq + 1) % 256
        mav.total_packets_sent += 1
        hdr = _HDR.pack(MAGIC_V2, len(payload), self.iflags, 0, seq, mav.srcSystem,
                        mav.srcComponent, msgid & 0xFFFF, msgid >> 16)
        body = hdr[1:] + payload
        crc = crc16(body + bytes((CRC_EXTRA[msgid],)))
        frame = hdr[:1] + body + _CRC.pack(crc)
        if self.signer is not None:
            return self.signer.append_signature(frame)
        return frame

    def named_value_float(self, t_ms: int, name: bytes, value: float) -> bytes:
        return self._frame(_ID_NVF, _NVF.pack(t_ms, value, name))

    def debug_vect(self, name: bytes, t_us: int, x: float, y: float, z: float) -> bytes:
        return self._frame(_ID_DBG, _DBG.pack(t_us, x, y, z, name))

    def set_attitude_target(self, t_ms: int, target_system: int, target_component: int,
                            type_mask: int, q, roll_rate: float, pitch_rate: float,
                            yaw_rate: float, thrust: float) -> bytes:
        return self._frame(_ID_SAT, _SAT.pack(t_ms, *q, roll_rate, pitch_rate, yaw_rate, thrust,
                                              target_system, target_component, type_mask))


class StateMsg:
    """ATTITUDE or LOCAL_POSITION_NED decoded by :func:`decode_state_frame`: the fields the
    service reads, under pymavlink's names, and ``get_type()``."""

    __slots__ = ("_type", "time_boot_ms", "x", "y", "z", "vx", "vy", "vz", "roll", "pitch",
                 "yaw", "rollspeed", "pitchspeed", "yawspeed")

    def get_type(self) -> str:
        return self._type


# msgid: (name, field names after time_boot_ms); both payloads are time_boot_ms + 6 floats
_STATE_FRAMES = {
    _ml.MAVLINK_MSG_ID_ATTITUDE: ("ATTITUDE", ("roll", "pitch", "yaw", "rollspeed", "pitchspeed",
                                               "yawspeed")),
    _ml.MAVLINK_MSG_ID_LOCAL_POSITION_NED: ("LOCAL_POSITION_NED", ("x", "y", "z", "vx", "vy", "vz")),
}
STATE_IDS = frozenset(_STATE_FRAMES)  # the ids decode_state_frame decodes
_STATE_BODY = struct.Struct("<Iffffff")
_STATE_EXTRA = {mid: bytes((CRC_EXTRA[mid],)) for mid in _STATE_FRAMES}


def decode_state_frame(frame: bytes, signed: bool = False) -> StateMsg | None:
    """An unsigned MAVLink 2 ATTITUDE or LOCAL_POSITION_NED frame decoded with struct and the
    C CRC, as pymavlink decodes it (trailing zeros restored; pinned by a test) at a fraction
    of the cost. None for any other frame, a bad CRC or a signed frame: the caller then hands
    the frame to pymavlink, which judges it. ``signed=True``: a signed frame whose signature
    the caller has verified (:class:`roam_mav.mavsign.Verifier`), decoded the same way."""
    if len(frame) < 12 or frame[0] != MAGIC_V2 or frame[2] != (SIGNED if signed else 0):
        return None
    msgid = frame[7] | frame[8] << 8 | frame[9] << 16
    spec = _STATE_FRAMES.get(msgid)
    n = frame[1]
    full = _STATE_BODY.size
    if spec is None or len(frame) != 12 + n + (TRAILER if signed else 0) or n > full or n == 0:
        return None
    if _CRC.unpack_from(frame, 10 + n)[0] != crc16(frame[1:10 + n] + _STATE_EXTRA[msgid]):
        return None
    payload = frame[10:10 + n]
    if n < full:
        payload += bytes(full - n)
    vals = _STATE_BODY.unpack(payload)
    m = StateMsg()
    m._type = spec[0]
    m.time_boot_ms = vals[0]
    for name, v in zip(spec[1], vals[1:], strict=True):
        setattr(m, name, v)
    return m
