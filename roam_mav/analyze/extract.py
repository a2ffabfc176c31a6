"""Turn the record stream into compact arrays (one pass, no message objects kept).

Each stream is an ``array('d')`` of interleaved rows, reshaped into a numpy array at the end;
``t`` is always the tlog timestamp in microseconds since the epoch (exact in float64).
"""

from __future__ import annotations

import struct
from array import array
from dataclasses import dataclass, field

import numpy as np

from roam_mav import telemetry as tm

from .reader import ScanReport, scan

MAX_EVENTS_TEXT = 20000

# message ids (common.xml)
HEARTBEAT = 0
ATTITUDE = 30
LOCAL_POSITION_NED = 32
GLOBAL_POSITION_INT = 33
SET_ATTITUDE_TARGET = 82
SET_POSITION_TARGET_LOCAL_NED = 84
SET_POSITION_TARGET_GLOBAL_INT = 86
SET_ACTUATOR_CONTROL_TARGET = 139
DEBUG_VECT = 250
NAMED_VALUE_FLOAT = 251
STATUSTEXT = 253
SETPOINT_IDS = (
    SET_ATTITUDE_TARGET,
    SET_POSITION_TARGET_LOCAL_NED,
    SET_POSITION_TARGET_GLOBAL_INT,
    SET_ACTUATOR_CONTROL_TARGET,
)

DEBUG_VECT_NAMES = (tm.REF_NED, tm.DHAT_LIN, tm.DHAT_ANG, tm.DTRU_LIN, tm.DTRU_ANG)
NVF_NAMES = (tm.SOLVE_US, tm.ITERS, tm.STEP_US, tm.WARM_START, tm.FAILSAFE, tm.QP_STATUS, tm.NPE)


def _key(name: str) -> bytes:
    return name.encode().ljust(10, b"\0")[:10]


@dataclass
class Streams:
    """Arrays extracted from one tlog (rows; column names in the comments)."""

    lpn: np.ndarray  # t, src, time_boot_ms, x, y, z, vx, vy, vz
    att: np.ndarray  # t, src, time_boot_ms, roll, pitch, yaw, p, q, r
    gpi: np.ndarray  # t, src, time_boot_ms, lat, lon, alt, relative_alt (degE7, mm)
    setpoints: np.ndarray  # t, src, msgid, a, b, c (82: thrust; 84: x, y, z)
    heartbeats: np.ndarray  # t, src, custom_mode, type, autopilot, base_mode, system_status
    dv: dict[str, np.ndarray]  # name -> t, src, time_usec, x, y, z
    nvf: dict[str, np.ndarray]  # name -> t, src, time_boot_ms, value
    statustext: list[tuple[float, int, int, str]] = field(default_factory=list)  # t, src, sev, text
    statustext_dropped: int = 0
    other_dv: dict[str, int] = field(default_factory=dict)
    other_nvf: dict[str, int] = field(default_factory=dict)


def extract(path, progress=None) -> tuple[Streams, ScanReport]:
    lpn, att, gpi, sp, hb = array("d"), array("d"), array("d"), array("d"), array("d")
    dv = {_key(n): array("d") for n in DEBUG_VECT_NAMES}
    nvf = {_key(n): array("d") for n in NVF_NAMES}
    other_dv: dict[bytes, int] = {}
    other_nvf: dict[bytes, int] = {}
    texts: list = []
    dropped = [0]

    u_lpn = struct.Struct("<Iffffff").unpack
    u_gpi = struct.Struct("<IiiiihhhH").unpack
    u_hb = struct.Struct("<IBBBBB").unpack
    u_dv = struct.Struct("<Qfff10s").unpack
    u_nvf = struct.Struct("<If10s").unpack
    u_st = struct.Struct("<B50sHB").unpack
    u_f = struct.Struct("<f").unpack_from
    u_sp84 = struct.Struct("<Ifff").unpack_from
    ext_lpn, ext_att, ext_gpi, ext_sp, ext_hb = lpn.extend, att.extend, gpi.extend, sp.extend, hb.extend
    dv_get, nvf_get = dv.get, nvf.get
    nan = float("nan")

    def h_lpn(t, src, p):
        ext_lpn((t, src) + u_lpn(p))

    def h_att(t, src, p):
        ext_att((t, src) + u_lpn(p))

    def h_gpi(t, src, p):
        ext_gpi((t, src) + u_gpi(p)[:5])

    def h_hb(t, src, p):
        ext_hb((t, src) + u_hb(p)[:5])

    def h_sp82(t, src, p):
        ext_sp((t, src, 82.0, u_f(p, 32)[0], nan, nan))

    def h_sp84(t, src, p):
        ext_sp((t, src, 84.0) + u_sp84(p)[1:])

    def h_sp_other(mid):
        def h(t, src, p):
            ext_sp((t, src, float(mid), nan, nan, nan))

        return h

    def h_dv(t, src, p):
        tu, x, y, z, name = u_dv(p)
        a = dv_get(name)
        if a is not None:
            a.extend((t, src, tu, x, y, z))
        else:
            other_dv[name] = other_dv.get(name, 0) + 1

    def h_nvf(t, src, p):
        tb, v, name = u_nvf(p)
        a = nvf_get(name)
        if a is not None:
            a.extend((t, src, tb, v))
        else:
            other_nvf[name] = other_nvf.get(name, 0) + 1

    def h_st(t, src, p):
        sev, text, _id, _chunk = u_st(p)
        if len(texts) < MAX_EVENTS_TEXT:
            texts.append((t, src, sev, text.split(b"\0", 1)[0].decode("utf-8", "replace")))
        else:
            dropped[0] += 1

    handlers = {
        LOCAL_POSITION_NED: h_lpn,
        ATTITUDE: h_att,
        GLOBAL_POSITION_INT: h_gpi,
        HEARTBEAT: h_hb,
        SET_ATTITUDE_TARGET: h_sp82,
        SET_POSITION_TARGET_LOCAL_NED: h_sp84,
        SET_POSITION_TARGET_GLOBAL_INT: h_sp_other(86),
        SET_ACTUATOR_CONTROL_TARGET: h_sp_other(139),
        DEBUG_VECT: h_dv,
        NAMED_VALUE_FLOAT: h_nvf,
        STATUSTEXT: h_st,
    }
    rep = scan(path, handlers, progress=progress)

    def mat(a, cols):
        return np.frombuffer(a, dtype=float).reshape(-1, cols) if len(a) else np.zeros((0, cols))

    def dec(k: bytes) -> str:
        return k.split(b"\0", 1)[0].decode("ascii", "replace")

    s = Streams(
        lpn=mat(lpn, 9),
        att=mat(att, 9),
        gpi=mat(gpi, 7),
        setpoints=mat(sp, 6),
        heartbeats=mat(hb, 7),
        dv={dec(k): mat(a, 6) for k, a in dv.items()},
        nvf={dec(k): mat(a, 4) for k, a in nvf.items()},
        statustext=texts,
        statustext_dropped=dropped[0],
        other_dv={dec(k): n for k, n in other_dv.items()},
        other_nvf={dec(k): n for k, n in other_nvf.items()},
    )
    return s, rep
