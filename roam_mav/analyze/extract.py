"""Turn the record stream into compact arrays (one pass, no message objects kept).

The scanner gathers the raw payloads of the wanted message ids back to back (plus log time
and source per record), without a Python call per record; they are decoded afterwards in one
go with numpy structured dtypes built from pymavlink's own wire formats. The result holds
float64 rows per stream; ``t`` is the tlog timestamp in microseconds since the epoch (exact
in float64).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from roam_mav import telemetry as tm

from .reader import Collected, ScanReport, _ml, scan

MAX_EVENTS_TEXT = 20000

# message ids (common.xml)
HEARTBEAT = 0
ATTITUDE = 30
LOCAL_POSITION_NED = 32
GLOBAL_POSITION_INT = 33
SET_ATTITUDE_TARGET = 82
ATTITUDE_TARGET = 83
SET_POSITION_TARGET_LOCAL_NED = 84
SET_POSITION_TARGET_GLOBAL_INT = 86
SET_ACTUATOR_CONTROL_TARGET = 139
DEBUG_VECT = 250
NAMED_VALUE_FLOAT = 251
STATUSTEXT = 253
ODOMETRY = 331
ODOMETRY_FRAMES = (1, 20)  # MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_FRD (as the service accepts)
SETPOINT_IDS = (
    SET_ATTITUDE_TARGET,
    SET_POSITION_TARGET_LOCAL_NED,
    SET_POSITION_TARGET_GLOBAL_INT,
    SET_ACTUATOR_CONTROL_TARGET,
)

DEBUG_VECT_NAMES = (tm.REF_NED, tm.DHAT_LIN, tm.DHAT_ANG, tm.DTRU_LIN, tm.DTRU_ANG)
NVF_NAMES = (tm.SOLVE_US, tm.ITERS, tm.STEP_US, tm.WARM_START, tm.FAILSAFE, tm.QP_STATUS, tm.NPE)


@dataclass
class Streams:
    """Arrays extracted from one tlog (rows; column names in the comments)."""

    lpn: np.ndarray  # t, src, time_boot_ms, x, y, z, vx, vy, vz
    odom: np.ndarray  # the same columns, from ODOMETRY in a local frame (time_usec / 1000)
    att: np.ndarray  # t, src, time_boot_ms, roll, pitch, yaw, p, q, r
    gpi: np.ndarray  # t, src, time_boot_ms, lat, lon, alt, relative_alt (degE7, mm)
    setpoints: np.ndarray  # t, src, msgid, a, b, c (82: thrust; 84: x, y, z)
    heartbeats: np.ndarray  # t, src, custom_mode, type, autopilot, base_mode, system_status
    echo: np.ndarray  # ATTITUDE_TARGET: t, src, time_boot_ms, thrust (the setpoint flown)
    dv: dict[str, np.ndarray]  # name -> t, src, time_usec, x, y, z
    nvf: dict[str, np.ndarray]  # name -> t, src, time_boot_ms, value
    statustext: list[tuple[float, int, int, str]] = field(default_factory=list)  # t, src, sev, text
    statustext_dropped: int = 0
    other_dv: dict[str, int] = field(default_factory=dict)
    other_nvf: dict[str, int] = field(default_factory=dict)

    WIDTHS: ClassVar[dict[str, int]] = {"lpn": 9, "odom": 9, "att": 9, "gpi": 7, "setpoints": 6,
                                        "heartbeats": 7, "echo": 4}

    @classmethod
    def of(cls, dv=None, nvf=None, **arrays) -> Streams:
        """Streams from the given arrays (lists of rows are fine), the rest empty: what the
        readers of other formats and the tests build."""
        kw = {k: np.zeros((0, w)) for k, w in cls.WIDTHS.items()}
        for k, a in arrays.items():
            if k in cls.WIDTHS:
                a = np.asarray(a, float).reshape(-1, cls.WIDTHS[k])
            kw[k] = a
        dv = {n: np.asarray((dv or {}).get(n, np.zeros((0, 6))), float).reshape(-1, 6)
              for n in dict.fromkeys([*DEBUG_VECT_NAMES, *(dv or {})])}
        nvf = {n: np.asarray((nvf or {}).get(n, np.zeros((0, 4))), float).reshape(-1, 4)
               for n in dict.fromkeys([*NVF_NAMES, *(nvf or {})])}
        return cls(dv=dv, nvf=nvf, **kw)


_NP = {"I": "<u4", "i": "<i4", "H": "<u2", "h": "<i2", "B": "u1", "b": "i1", "f": "<f4", "d": "<f8",
       "Q": "<u8", "q": "<i8", "c": "S1"}


def wire_dtype(msgid: int) -> np.dtype:
    """numpy dtype of a message's payload in wire order, from pymavlink's struct format."""
    cls = _ml.mavlink_map[msgid]
    fmt = cls.unpacker.format
    fmt = fmt.decode() if isinstance(fmt, bytes) else fmt
    fields = []
    for (count, code), name in zip(re.findall(r"(\d*)([A-Za-z])", fmt.lstrip("<")), cls.ordered_fieldnames,
                                   strict=True):
        n = int(count) if count else 1
        if code == "s":
            fields.append((name, f"S{n}"))
        elif n > 1:
            fields.append((name, _NP[code], (n,)))
        else:
            fields.append((name, _NP[code]))
    dt = np.dtype(fields)
    assert dt.itemsize == cls.unpacker.size, (msgid, dt, cls.unpacker.size)
    return dt


def _records(c: Collected) -> np.ndarray:
    dt = wire_dtype(c.msgid)
    return np.frombuffer(c.payloads, dtype=dt) if len(c) else np.zeros(0, dt)


def _cols(c: Collected, rec: np.ndarray, names, mask=None) -> np.ndarray:
    """float64 rows: t, src, then the named fields."""
    t = np.frombuffer(c.t_us, dtype=np.int64) if len(c) else np.zeros(0, np.int64)
    src = np.frombuffer(c.src, dtype=np.uint16) if len(c) else np.zeros(0, np.uint16)
    if mask is not None:
        t, src, rec = t[mask], src[mask], rec[mask]
    out = np.empty((len(rec), 2 + len(names)))
    out[:, 0] = t
    out[:, 1] = src
    for k, n in enumerate(names):
        out[:, 2 + k] = rec[n]
    return out


WANTED = (LOCAL_POSITION_NED, ODOMETRY, ATTITUDE, GLOBAL_POSITION_INT, HEARTBEAT, *SETPOINT_IDS, DEBUG_VECT,
          NAMED_VALUE_FLOAT, STATUSTEXT, ATTITUDE_TARGET)


def extract(path, progress=None) -> tuple[Streams, ScanReport]:
    rep = scan(path, progress=progress, collect=WANTED)
    col = rep.collected
    rep.collected = {}  # the payloads are decoded below and dropped

    def take(mid, names, mask=None):
        c = col.pop(mid)
        rec = _records(c)
        out = _cols(c, rec, names, None if mask is None else mask(rec))
        del c, rec
        return out

    lpn = take(LOCAL_POSITION_NED, ("time_boot_ms", "x", "y", "z", "vx", "vy", "vz"))
    c = col.pop(ODOMETRY)
    rec = _records(c)
    odom = _cols(c, rec, ("time_usec", "x", "y", "z", "vx", "vy", "vz"),
                 np.isin(rec["frame_id"], ODOMETRY_FRAMES) if len(rec) else None)
    odom[:, 2] *= 1e-3  # us -> ms, like time_boot_ms
    del c, rec
    att = take(ATTITUDE, ("time_boot_ms", "roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"))
    gpi = take(GLOBAL_POSITION_INT, ("time_boot_ms", "lat", "lon", "alt", "relative_alt"))
    hb = take(HEARTBEAT, ("custom_mode", "type", "autopilot", "base_mode", "system_status"))
    echo = take(ATTITUDE_TARGET, ("time_boot_ms", "thrust"))

    sps = []
    for mid in SETPOINT_IDS:
        c = col.pop(mid)
        if not len(c):
            continue
        rec = _records(c)
        rows = _cols(c, rec, ())
        sp = np.full((len(rows), 6), np.nan)
        sp[:, :2] = rows
        sp[:, 2] = mid
        if mid == SET_ATTITUDE_TARGET:
            sp[:, 3] = rec["thrust"]
        elif mid == SET_POSITION_TARGET_LOCAL_NED:
            sp[:, 3], sp[:, 4], sp[:, 5] = rec["x"], rec["y"], rec["z"]
        sps.append(sp)
    setpoints = np.concatenate(sps) if sps else np.zeros((0, 6))
    if len(sps) > 1:
        setpoints = setpoints[np.argsort(setpoints[:, 0], kind="stable")]

    def named(mid, ours, fields):
        c = col.pop(mid)
        rec = _records(c)
        names = rec["name"] if len(rec) else np.zeros(0, "S10")
        out = {n: _cols(c, rec, fields, names == n.encode()) for n in ours}
        other = {}
        if len(names):
            known = np.isin(names, [n.encode() for n in ours])
            vals, cnt = np.unique(names[~known], return_counts=True)
            other = {v.decode("ascii", "replace"): int(k) for v, k in zip(vals, cnt, strict=True)}
        return out, other

    dv, other_dv = named(DEBUG_VECT, DEBUG_VECT_NAMES, ("time_usec", "x", "y", "z"))
    nvf, other_nvf = named(NAMED_VALUE_FLOAT, NVF_NAMES, ("time_boot_ms", "value"))

    c = col.pop(STATUSTEXT)
    rec = _records(c)
    texts = []
    open_chunks: dict = {}  # (src, id) -> (index in texts, last chunk_seq): MAVLink 2 long texts
    for k in range(min(len(rec), MAX_EVENTS_TEXT)):
        src, tid, seq = int(c.src[k]), int(rec["id"][k]), int(rec["chunk_seq"][k])
        raw = rec["text"][k]
        text = raw.split(b"\0", 1)[0].decode("utf-8", "replace")
        prev = open_chunks.get((src, tid)) if tid else None
        if prev is not None and seq == prev[1] + 1:
            j = prev[0]
            texts[j] = texts[j][:3] + (texts[j][3] + text,)
        else:
            texts.append((float(c.t_us[k]), src, int(rec["severity"][k]), text))
            j = len(texts) - 1
        if tid:
            if len(raw) == 50 and b"\0" not in raw:  # a full chunk: more may follow
                open_chunks[(src, tid)] = (j, seq)
            else:
                open_chunks.pop((src, tid), None)
    s = Streams(lpn=lpn, odom=odom, att=att, gpi=gpi, setpoints=setpoints, heartbeats=hb, echo=echo,
                dv=dv, nvf=nvf,
                statustext=texts, statustext_dropped=max(0, len(rec) - MAX_EVENTS_TEXT),
                other_dv=other_dv, other_nvf=other_nvf)
    return s, rep
