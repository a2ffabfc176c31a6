"""``analyze`` of a PX4 ULog or an ArduPilot DataFlash log: the log as read by
:mod:`roam_mav.logs` (one reader per format, shared with ``roam-mav identify``), turned into
the streams the report's sections take (:class:`~roam_mav.analyze.extract.Streams`), so the
figures are the same definitions as for a tlog.

What goes where: the vehicle's position (``vehicle_local_position``; XKF1/NKF1) is the local
position stream, its attitude the ATTITUDE stream, the position reference (our own REF_NED as
PX4 logs it, else ``trajectory_setpoint``; GUIP, else PSCN/PSCE/PSCD) the REF_NED stream, our
other DEBUG_VECT and NAMED_VALUE_FLOAT values as PX4 logs them (debug_vect, debug_key_value:
RM_FS, RM_SOLVEUS, DHAT_LIN...) the service's streams, the
autopilot's mode (``vehicle_status.nav_state`` as the custom_mode PX4 reports for it; MODE)
and arming the autopilot's heartbeats, its logged messages (MSG, ERR) the STATUSTEXTs. All on
the autopilot's boot clock (times since the first record, ``start_utc`` null). A log of the
autopilot holds no MAVLink setpoints a companion sent nor the service's internals: those
figures are null with that reason (the internals: unless the companion's values reached the log).
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

import numpy as np

from roam_mav import telemetry as tm

from .core import DEFAULT_CONVERGE_M, FlightAnalysis, analyze_streams, analyze_tlog
from .extract import DEBUG_VECT_NAMES, MAX_EVENTS_TEXT, NVF_NAMES, Streams
from .reader import ScanReport

if TYPE_CHECKING:  # roam_mav.logs imports this package's reader: imported where used
    from roam_mav.logs import FlightLog

AP = 0x0101  # the source the autopilot's records take (system 1, component 1)
SVC = 0x01BF  # and the service's own values (component 191, as it sends them)
MAV_AUTOPILOT = {"px4": 12, "ardupilot": 3}
MAV_TYPE = {"multirotor": 2, "fixed-wing": 1, "rover": 10, "Rover": 10, "Sub": 12, "airship": 7}
FORMAT_NAME = {"ulog": "PX4 ULog", "dataflash": "ArduPilot DataFlash log"}
ARTICLE = {"ulog": "a", "dataflash": "an"}
CUSTOM_MODE_ENABLED, SAFETY_ARMED = 1, 128  # HEARTBEAT base_mode flags
MAV_STATE_ACTIVE = 4


def _us(t) -> np.ndarray:
    return np.round(np.asarray(t, float) * 1e6)


def _rows(a: np.ndarray, cols: int) -> np.ndarray:
    """A FlightLog series (t s, columns) as stream rows: t us, source, t ms, the columns."""
    out = np.empty((len(a), 3 + cols))
    out[:, 0] = _us(a[:, 0])
    out[:, 1] = AP
    out[:, 2] = a[:, 0] * 1e3
    out[:, 3:] = a[:, 1 : 1 + cols]
    return out


def _heartbeats(log: FlightLog, vtype: int) -> np.ndarray:
    """The autopilot's mode and arming as heartbeat rows, one at each change of either."""
    mode = log.get("mode")
    if not len(mode):
        return np.zeros((0, 7))
    armed = log.get("armed")
    t = np.unique(np.concatenate([mode[:, 0], armed[:, 0]]))
    t = t[t >= mode[0, 0]]
    cm = mode[np.searchsorted(mode[:, 0], t, side="right") - 1, 1]
    if len(armed):
        i = np.searchsorted(armed[:, 0], t, side="right") - 1
        arm = np.where(i >= 0, armed[np.clip(i, 0, None), 1], 0.0) > 0.5
    else:
        arm = np.zeros(len(t), bool)
    hb = np.empty((len(t), 7))
    hb[:, 0] = _us(t)
    hb[:, 1] = AP
    hb[:, 2] = cm
    hb[:, 3] = vtype
    hb[:, 4] = MAV_AUTOPILOT.get(log.autopilot, 0)
    hb[:, 5] = CUSTOM_MODE_ENABLED | np.where(arm, SAFETY_ARMED, 0)
    hb[:, 6] = MAV_STATE_ACTIVE
    return hb


def streams_from_log(log: FlightLog) -> tuple[Streams, ScanReport]:
    """The streams of a ULog or DataFlash :class:`~roam_mav.logs.FlightLog`, and the read report
    (its damaged spans, its records per topic or message, its time span)."""
    vtype = MAV_TYPE.get(log.vehicle, 0)
    ref = log.get("reference")
    dv_ref = np.empty((len(ref), 6))
    dv_ref[:, 0] = _us(ref[:, 0])
    dv_ref[:, 1] = AP
    dv_ref[:, 2] = dv_ref[:, 0]
    dv_ref[:, 3:] = ref[:, 1:4]
    dv = {tm.REF_NED: dv_ref}
    for name in DEBUG_VECT_NAMES:
        v = log.named_vectors.get(name)
        if name != tm.REF_NED and v is not None and len(v):
            dv[name] = np.column_stack([_us(v[:, 0]), np.full(len(v), SVC), _us(v[:, 0]), v[:, 1:4]])
    nvf = {name: np.column_stack([_us(v[:, 0]), np.full(len(v), SVC), v[:, 0] * 1e3, v[:, 1]])
           for name, v in log.named_values.items() if name in NVF_NAMES and len(v)}
    texts = [(float(_us(t)), AP, int(sev), text) for t, sev, text in log.messages]
    s = Streams.of(lpn=_rows(log.get("position"), 6), att=_rows(log.get("attitude"), 6),
                   heartbeats=_heartbeats(log, vtype), dv=dv, nvf=nvf,
                   statustext=texts[:MAX_EVENTS_TEXT],
                   statustext_dropped=max(0, len(texts) - MAX_EVENTS_TEXT))
    times = [a[[0, -1], 0] for a in log.series.values() if len(a)]
    times += [np.array([m[0], m[0]]) for m in log.messages[:1] + log.messages[-1:]]
    first = float(min(x[0] for x in times))
    last = float(max(x[1] for x in times))
    rep = ScanReport(
        path=log.path, file_bytes=log.file_bytes, records=int(sum(log.counts.values())),
        skipped=list(log.skipped), skipped_regions=len(log.skipped),
        skipped_bytes=int(sum(k.length for k in log.skipped)),
        first_t_us=float(_us(first)), last_t_us=float(_us(last)),
        named_counts=dict(log.counts), boot_clock=True)
    return s, rep


def analyze_log(log: FlightLog, converge_threshold_m: float = DEFAULT_CONVERGE_M,
                keep_series: bool = True) -> FlightAnalysis:
    """The report of a ULog or DataFlash log already read with :func:`roam_mav.logs.read_log`."""
    if log.kind not in FORMAT_NAME:
        raise ValueError(f"{log.path}: analyze_log takes a ULog or DataFlash log, not a {log.kind}")
    fmt = FORMAT_NAME[log.kind]
    a_fmt = f"{ARTICLE[log.kind]} {fmt}"
    s, rep = streams_from_log(log)
    companion = f"{a_fmt} holds the autopilot's own topics, not the MAVLink messages a companion sent"
    service = f"the service's internals (NAMED_VALUE_FLOAT) are not in {a_fmt}"
    absent = {
        "setpoint_rate": f"{companion} (no setpoint messages)",
        "latency": f"{companion} (no setpoint messages)",
    }
    if not any(len(v) for v in s.nvf.values()):
        absent.update(dict.fromkeys(("live_npe", "step_latency", "solve_time", "iterations", "warm_start",
                                     "qp_status"), service))
    if not (len(s.dv[tm.DHAT_LIN]) or len(s.dv[tm.DHAT_ANG])):
        absent["observer_rmse"] = f"no disturbance estimate (DHAT_*, debug_vect) in {a_fmt}"
    if not len(s.dv[tm.REF_NED]):
        why = log.missing.get("reference", "no position reference in the log")
        absent.update(npe=why, rmse=why, time_to_converge="no NPE")
    if not log.has("position"):
        absent["trajectory"] = log.missing.get("position", "no position in the log")
        absent["npe"] = absent["rmse"] = "no local position in the log"
    fa = analyze_streams(s, rep, converge_threshold_m, keep_series, absent=absent)
    fa.log_format = log.kind
    # the service shows in such a log only as its own values reaching the autopilot
    fa.service_present = bool(log.sources.get("reference", "").startswith("debug_vect")
                              or any(len(v) for v in s.nvf.values()))
    fa.reference_source = log.sources.get("reference") if len(s.dv[tm.REF_NED]) else None
    if log.has("position"):
        fa.position_source = log.sources["position"]
    fa.vehicle = {"autopilot_source": log.kind, "autopilot": MAV_AUTOPILOT.get(log.autopilot),
                  "type": MAV_TYPE.get(log.vehicle, 0)}
    if not log.has("mode"):
        fa.notes.append(f"no flight mode in the log ({log.missing.get('mode', 'not recorded')}): "
                        "engagement cannot be told")
    fa.notes += [n for n in log.notes if not n.startswith("damaged:")]
    fa.notes.append(f"{fmt}: times are the autopilot's boot clock, from its first record")
    return fa


def analyze_file(path, converge_threshold_m: float = DEFAULT_CONVERGE_M, progress: bool | None = None,
                 keep_series: bool = True) -> FlightAnalysis:
    """A tlog, a PX4 ULog or an ArduPilot DataFlash log, told by its first bytes. Raises
    :class:`roam_mav.analyze.TlogError` (a tlog that is not one) or
    :class:`roam_mav.logs.LogError` (a ULog or DataFlash log that cannot be read), each naming
    the file and what is wrong."""
    from roam_mav.logs import LogError, read_log, sniff

    path = os.fspath(path)
    try:
        kind = sniff(path)
    except OSError as e:
        raise LogError(f"{path}: cannot read it: {e.strerror or e}") from None
    if kind == "tlog":
        return analyze_tlog(path, converge_threshold_m, progress, keep_series)
    log = read_log(path)
    if log.kind != kind:  # pragma: no cover - read_log sniffs the same way
        raise LogError(f"{path}: read as {log.kind}, expected {kind}")
    return analyze_log(log, converge_threshold_m, keep_series)
