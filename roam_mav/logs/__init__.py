"""Flight logs of any origin as one time-series structure (:class:`FlightLog`).

``read_log(path)`` tells the format from the file's first bytes and reads it:

* tlog (the service's own, or a ground station's): through ``roam_mav.analyze.reader.scan``,
  the damage-tolerant record scanner with pymavlink's dialect and CRCs, and
  ``roam_mav.analyze.extract.wire_dtype`` (pymavlink's wire formats as numpy dtypes);
* PX4 ULog (``ULog`` magic): pyulog;
* ArduPilot DataFlash ``.BIN`` (0xA3 0x95): pymavlink's DFReader.

Damage: what a reader could not decode is listed in ``skipped`` (offset, length, reason: the
same :class:`~roam_mav.analyze.reader.Skip` as the tlog scanner's) and named in ``notes``; the
libraries' own messages about it are caught, not printed.

Every series is in MAVLink's frames (local NED, body FRD), angles in rad, on the vehicle's
clock in seconds (the autopilot's own time stamps where the format has them). Rows are sorted
by time with repeated time stamps dropped. A series the log does not have is an empty array
of the right width, and ``missing`` says why. A file that is not a flight log, or that holds
nothing of a vehicle, raises :class:`LogError` whose message names the file and what is wrong.
"""

from __future__ import annotations

import contextlib
import io
import os
import sys
import tempfile
from dataclasses import dataclass, field

import numpy as np

from roam_mav.analyze.reader import Skip

ULOG_MAGIC = b"ULog\x01\x12\x35"
DATAFLASH_MAGIC = b"\xa3\x95"
G0 = 9.80665  # standard gravity, m/s^2 (IMU scales)

# columns of each series (after the time column ``t``)
COLUMNS = {
    "attitude": ("roll", "pitch", "yaw", "p", "q", "r"),          # rad, rad/s (FRD)
    "attitude_sp": ("roll", "pitch", "yaw", "thrust"),           # rad; thrust normalized 0..1
    "rates_sp": ("p", "q", "r"),                                  # rad/s (FRD)
    "thrust": ("thrust",),                                        # normalized thrust command
    "position": ("x", "y", "z", "vx", "vy", "vz"),                # m, m/s (NED)
    "accel": ("ax", "ay", "az"),                                  # m/s^2, kinematic, NED
    "airborne": ("airborne",),                                    # 1/0, step series
    "armed": ("armed",),                                          # 1/0, step series
    "reference": ("x", "y", "z"),                                 # m (NED): the position reference
    "mode": ("custom_mode",),                                     # HEARTBEAT.custom_mode, step series
}


class LogError(ValueError):
    """The file cannot be read as a flight log; the message names the file and the problem."""


@dataclass
class FlightLog:
    path: str
    kind: str                       # "tlog", "ulog", "dataflash"
    vehicle: str = "unknown"        # "multirotor", "fixed-wing", "rover", ... or "unknown"
    autopilot: str = "unknown"      # "px4", "ardupilot", "unknown"
    series: dict[str, np.ndarray] = field(default_factory=dict)   # name -> (N, 1 + columns)
    sources: dict[str, str] = field(default_factory=dict)         # name -> where it came from
    missing: dict[str, str] = field(default_factory=dict)         # name -> why it is absent
    params: dict[str, float] = field(default_factory=dict)        # autopilot parameters
    notes: list[str] = field(default_factory=list)                # damage, choices made
    messages: list[tuple[float, int, str]] = field(default_factory=list)  # t, MAV_SEVERITY, text
    skipped: list[Skip] = field(default_factory=list)             # damaged spans of the file
    file_bytes: int = 0
    counts: dict[str, int] = field(default_factory=dict)          # records per message/topic
    # the companion's own DEBUG_VECT / NAMED_VALUE_FLOAT as the autopilot logged them (PX4:
    # debug_vect, debug_key_value): name -> rows (t, x, y, z) / (t, value), in time order
    named_vectors: dict[str, np.ndarray] = field(default_factory=dict)
    named_values: dict[str, np.ndarray] = field(default_factory=dict)

    def get(self, name: str) -> np.ndarray:
        a = self.series.get(name)
        return a if a is not None else np.zeros((0, 1 + len(COLUMNS[name])))

    def has(self, name: str) -> bool:
        return len(self.get(name)) > 0

    def set(self, name: str, t, cols, source: str) -> None:
        """Store a series from its time stamps (s) and columns: finite rows only, sorted, one
        row per time stamp."""
        t = np.asarray(t, float).reshape(-1)
        a = np.column_stack([t, *[np.asarray(c, float).reshape(-1) for c in cols]])
        if a.shape[1] != 1 + len(COLUMNS[name]):
            raise ValueError(f"{name}: {a.shape[1] - 1} columns, expected {len(COLUMNS[name])}")
        a = a[np.isfinite(a[:, 0])]
        ok = np.all(np.isfinite(a[:, 1:]), axis=1) if name not in ("attitude_sp",) else \
            np.all(np.isfinite(a[:, 1:3]), axis=1)
        a = a[ok]
        a = a[np.argsort(a[:, 0], kind="stable")]
        if len(a):
            a = a[np.r_[True, np.diff(a[:, 0]) > 0]]
        if len(a):
            self.series[name] = a
            self.sources[name] = source
            self.missing.pop(name, None)

    def duration_s(self) -> float:
        t = [a[[0, -1], 0] for a in self.series.values() if len(a)]
        if not t:
            return 0.0
        return float(max(x[1] for x in t) - min(x[0] for x in t))

    def summary(self) -> dict:
        return {"path": self.path, "kind": self.kind, "vehicle": self.vehicle,
                "autopilot": self.autopilot, "duration_s": round(self.duration_s(), 3),
                "series": {k: {"rows": int(len(v)), "source": self.sources.get(k, "")}
                           for k, v in self.series.items()},
                "missing": dict(self.missing), "notes": list(self.notes)}


def sniff(path) -> str:
    with open(path, "rb") as f:
        head = f.read(16)
    if head.startswith(ULOG_MAGIC):
        return "ulog"
    if head.startswith(DATAFLASH_MAGIC):
        return "dataflash"
    return "tlog"


def read_log(path) -> FlightLog:
    """Read ``path`` (tlog, ULog or DataFlash .BIN) into a :class:`FlightLog`; LogError if not."""
    path = os.fspath(path)
    if os.path.isdir(path):
        raise LogError(f"{path}: is a directory, not a flight log")
    if not os.path.exists(path):
        raise LogError(f"{path}: no such file")
    try:
        kind = sniff(path)
    except OSError as e:
        raise LogError(f"{path}: cannot read it: {e.strerror or e}") from None
    if kind == "ulog":
        from .ulog import read_ulog as reader
    elif kind == "dataflash":
        from .dataflash import read_dataflash as reader
    else:
        from .tlog import read_tlog as reader
    log = reader(path)
    if not (log.has("attitude") or log.has("position")):
        name = {"ulog": "PX4 ULog", "dataflash": "ArduPilot DataFlash log"}.get(kind, kind)
        damage = next((f"; {n}" for n in log.notes if n.startswith("damaged:")), "")
        raise LogError(f"{path}: a {name} with neither attitude nor position of a vehicle "
                       f"({'; '.join(f'{k}: {v}' for k, v in log.missing.items()) or 'nothing usable'})"
                       f"{damage}")
    return log


@contextlib.contextmanager
def caught_output(out: list):
    """Run a log library quietly: what it prints (from Python, or from C on the file
    descriptors 1 and 2, as pymavlink's fast DataFlash indexer does) is appended to ``out`` as
    one string when the block ends, for the reader to turn into damage notes."""
    buf = io.StringIO()
    saved = []
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except (AttributeError, ValueError):  # pragma: no cover - a closed or odd stream
        pass
    with tempfile.TemporaryFile() as tmp:
        try:
            for fd in (1, 2):
                try:
                    saved.append((fd, os.dup(fd)))
                    os.dup2(tmp.fileno(), fd)
                except OSError:  # no such descriptor (a daemon): nothing to catch there
                    pass
            with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
                yield
        finally:
            for fd, dup in saved:
                os.dup2(dup, fd)
                os.close(dup)
            tmp.seek(0)
            out.append(buf.getvalue() + tmp.read().decode("utf-8", "replace"))


def merge_offsets(offsets, reason: str) -> list[Skip]:
    """Byte offsets (each one bad byte) as spans of consecutive bytes."""
    out: list[Skip] = []
    for o in sorted(set(int(x) for x in offsets)):
        if out and o == out[-1].offset + out[-1].length:
            out[-1].length += 1
        else:
            out.append(Skip(o, 1, reason))
    return out


def step_lookup(series: np.ndarray, t, default=np.nan, col: int = 1) -> np.ndarray:
    """The value of a step series (held from each row's time until the next) at times ``t``."""
    t = np.asarray(t, float)
    if not len(series):
        return np.full(t.shape, default, float)
    i = np.searchsorted(series[:, 0], t, side="right") - 1
    out = series[np.clip(i, 0, None), col].astype(float)
    out[i < 0] = default
    return out


def world_accel(att: np.ndarray, t, f_body: np.ndarray) -> np.ndarray:
    """Kinematic acceleration (N, 3; NED) at times ``t`` from the specific force ``f_body``
    (N, 3; body FRD, what an accelerometer measures): R(attitude) f + g e_down, the attitude
    interpolated from the ``attitude`` series."""
    from roam_mav import frames

    t = np.asarray(t, float)
    roll = np.interp(t, att[:, 0], att[:, 1])
    pitch = np.interp(t, att[:, 0], att[:, 2])
    yaw = np.interp(t, att[:, 0], np.unwrap(att[:, 3]))
    out = np.empty((len(t), 3))
    for k in range(len(t)):
        out[k] = frames.rot_zyx(roll[k], pitch[k], yaw[k]) @ f_body[k]
    out[:, 2] += G0
    return out


__all__ = ["COLUMNS", "FlightLog", "LogError", "caught_output", "merge_offsets", "read_log", "sniff",
           "step_lookup", "world_accel"]
