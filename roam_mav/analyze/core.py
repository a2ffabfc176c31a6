"""Flight analysis of a tlog (or of a ULog or DataFlash log, :mod:`roam_mav.analyze.fromlog`):
the metrics, as a library call.

The report is a sequence of sections, each a function of the decoded streams
(:class:`~roam_mav.analyze.extract.Streams`) and of the sections before it, each returning its
figures with its own notes and reasons for what the log cannot tell: ``vehicle_section``,
``trajectory_section`` (positions, the time base, attitude, the state stream),
``engagement_section``, ``tracking_section``, ``setpoints_section``, ``latency_section``,
``solver_section``, ``observer_section``, ``events_section``, ``read_section``;
:func:`analyze_streams` joins them into a :class:`FlightAnalysis`.

Definitions (the service's live figure uses the same distance, ``roam_mav.metrics.PathDistance``,
against the reference it flew from 3 s before to 1 s after the sample):

* **Engaged samples**: the LOCAL_POSITION_NED samples (from the autopilot, system 1 component
  1 unless the log says otherwise) taken while the controller was engaged - the last RM_FS
  value of the step the sample triggered (the first RM_FS logged after the sample and before
  the next sample; else the last RM_FS before it) equals ``FAILSAFE_CODES["engaged"]``; when the log has
  no RM_FS, while the autopilot's heartbeat reports OFFBOARD (PX4 main mode 6; GUIDED or
  GUIDED_NOGPS on ArduPilot Copter: ``roam_mav.modes``); when it has neither, all samples
  (and the report says so).
* **Nearest-point error (NPE)**: for each engaged sample, the distance to the reference
  polyline, whose vertices are the REF_NED points recorded over the whole flight, in log order
  (``roam_mav.metrics.PathDistance``). ``npe_avg_m`` is the mean over the engaged samples,
  ``npe_terminal_m`` the error of the last engaged sample.
* **Per-axis RMSE** (N, E, D): RMS of position minus the reference interpolated at the
  sample's log time (REF_NED is logged when the setpoint is sent), engaged samples inside the
  reference's time span.
* **Time to converge**: seconds from the first engaged sample until the NPE stays within the
  threshold (``roam_mav.metrics.time_to_converge``); null if it never settles.
* **Setpoints**: the SET_ATTITUDE_TARGET / SET_POSITION_TARGET_* / SET_ACTUATOR_CONTROL_TARGET
  messages in the log; rate = (n - 1) / span; a gap is an interval over 1.5x the median
  interval (the 20 largest are listed); jitter = standard deviation of the intervals.
* **State stream**: rate and largest interval of the position samples (``state_max_gap_log_ms``
  on the log clock: what a staleness watchdog on the companion sees).
* **Latency**: for each setpoint, the age of the newest logged state (LOCAL_POSITION_NED)
  at the moment it was logged - meaningful when both ends are logged by the same writer, as
  our service does; RM_STEPUS is the service's own measure of the same thing.
* **Live NPE**: the service's own RM_NPE values, the last one and the mean of those logged
  while engaged (RM_FS), for comparison with ``npe_avg_m``.
* **Observer RMSE**: DHAT_LIN/DHAT_ANG minus DTRU_LIN/DTRU_ANG (SITL only), the truth
  interpolated at the estimate's vehicle time (DEBUG_VECT time_usec), per channel.

Times in the output are seconds since the first good record of the tlog, on the log's clock
(``time_base: "log"``) - unless the vehicle's clock (time_boot_ms of the position samples) ran
more than 5 % off it, as in a lockstep simulation: then times, durations, rates, gaps and
jitter are on the vehicle's clock (``time_base: "vehicle"``: each record takes the
time_boot_ms of the newest position sample logged at or before it) and
``setpoint_rate_log_hz`` / ``duration_log_s`` keep the log-clock figures. Latencies are
always on the log clock (the logger saw both ends).
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
from dataclasses import asdict, dataclass, field

import numpy as np

from roam_mav import frames, modes
from roam_mav import metrics as rm_metrics
from roam_mav import telemetry as tm

from .extract import Streams, extract
from .reader import ScanReport

ENGAGED = tm.FAILSAFE_CODES["engaged"]
FS_NAMES = {v: k for k, v in tm.FAILSAFE_CODES.items()}
WS_NAMES = {v: k for k, v in tm.WARM_START_CODES.items()}
QP_NAMES = {v: k for k, v in tm.QP_STATUS_CODES.items()}
FS_FAILSAFE = {tm.FAILSAFE_CODES["stale_state"]}
FS_OVERRIDE = {tm.FAILSAFE_CODES["pilot_override"]}  # the pilot took over: no failsafe

MAV_AUTOPILOT_INVALID = 8
NON_VEHICLE_TYPES = {6, 18, 26, 27, 30, 31}  # GCS, onboard controller, gimbal, ADSB, camera...
STATE_NAMES = {
    0: "UNINIT",
    1: "BOOT",
    2: "CALIBRATING",
    3: "STANDBY",
    4: "ACTIVE",
    5: "CRITICAL",
    6: "EMERGENCY",
    7: "POWEROFF",
    8: "FLIGHT_TERMINATION",
}
SEVERITY = ["EMERGENCY", "ALERT", "CRITICAL", "ERROR", "WARNING", "NOTICE", "INFO", "DEBUG"]
DEFAULT_CONVERGE_M = 0.1


# ------------------------------------------------------------------------------------------
# the shared NPE definition
@dataclass
class NpeResult:
    errors: np.ndarray  # per sample (m)
    avg_m: float | None
    terminal_m: float | None


MAX_CHAINS = 64


def reference_chains(ref_points) -> list[np.ndarray]:
    """The reference polyline as few pieces without repeated segments.

    A reference flown lap after lap repeats its segments exactly (REF_NED is float32), and a
    k-d tree over hundreds of coincident laps is very slow to query. The polyline as a set of
    points is unchanged by dropping the segments that repeat an earlier one; what is left
    splits into chains of consecutive segments (one for repeated laps), each split again where
    it returns to one of its own vertices, so that every piece's vertices are distinct (the
    nearest vertex, which PathDistance refines from, is then unique). The minimum over the
    pieces checks at least the segments PathDistance on the whole sequence would. More than
    ``MAX_CHAINS`` pieces: the whole polyline, as it came.
    """
    r = np.asarray(ref_points, float).reshape(-1, 3)
    r = r[np.all(np.isfinite(r), axis=1)]
    if len(r) > 1:  # repeated points (hover) add nothing to the polyline but zero-length segments
        r = r[np.r_[True, np.any(np.diff(r, axis=0) != 0, axis=1)]]
    if len(r) < 3:
        return [r] if len(r) else []
    seg = np.hstack([r[:-1], r[1:]])
    _, first = np.unique(seg, axis=0, return_index=True)
    if len(first) == len(seg):
        chains = [r]
    else:
        keep = np.zeros(len(seg), bool)
        keep[first] = True
        idx = np.nonzero(keep)[0]
        breaks = np.nonzero(np.diff(idx) != 1)[0]
        if len(breaks) + 1 > MAX_CHAINS:
            return [r]
        starts = np.r_[idx[0], idx[breaks + 1]]
        ends = np.r_[idx[breaks], idx[-1]]  # last segment index of each chain
        chains = [r[a : b + 2] for a, b in zip(starts, ends, strict=True)]
    out = []
    for c in chains:
        out += _split_repeated_vertices(c)
    return out if len(out) <= MAX_CHAINS else [r]


def _split_repeated_vertices(c: np.ndarray) -> list[np.ndarray]:
    """Split a chain where it comes back to one of its own vertices (a closed lap), so that
    each piece's nearest vertex - what PathDistance refines from - is unique in the piece."""
    _, inv, cnt = np.unique(c, axis=0, return_inverse=True, return_counts=True)
    if np.all(cnt == 1):
        return [c]
    inv = inv.reshape(-1)
    pieces, start, seen = [], 0, set()
    for j, k in enumerate(inv.tolist()):
        if k in seen:
            pieces.append(c[start:j])
            start = j - 1
            seen = {int(inv[j - 1])}
        seen.add(k)
    pieces.append(c[start:])
    return pieces


def npe_from_samples(positions, ref_points) -> NpeResult:
    """Nearest-point error of ``positions`` (N, 3) against the polyline through ``ref_points``
    (M, 3), in order - the definition shared by ``roam-mav analyze`` and the live figure.

    Both in the same frame (local NED for the service); non-finite rows are ignored. The
    distance is ``roam_mav.metrics.PathDistance`` against the polyline (taken as the chains of
    :func:`reference_chains`, the same point set). ``avg_m`` is the mean over the samples,
    ``terminal_m`` the last sample's error; empty input gives ``None`` figures.
    """
    p = np.asarray(positions, float).reshape(-1, 3)
    p = p[np.all(np.isfinite(p), axis=1)]
    chains = reference_chains(ref_points)
    if len(p) == 0 or not chains:
        return NpeResult(np.zeros(0), None, None)
    e = rm_metrics.PathDistance(chains[0])(p)
    for c in chains[1:]:
        e = np.minimum(e, rm_metrics.PathDistance(c)(p))
    return NpeResult(e, float(np.mean(e)), float(e[-1]))


# ------------------------------------------------------------------------------------------
@dataclass
class FlightSeries:
    """Arrays kept for the plots (times in s since the first record)."""

    t_pos: np.ndarray
    pos: np.ndarray  # N, 3 local NED
    engaged: np.ndarray  # bool per position sample
    t_ref: np.ndarray
    ref: np.ndarray  # M, 3 local NED
    t_npe: np.ndarray
    npe: np.ndarray
    axis_err: np.ndarray  # engaged samples within ref span: pos - ref(t), (K, 3)
    t_axis_err: np.ndarray
    t_setpoints: np.ndarray
    t_att: np.ndarray
    att: np.ndarray           # K, 3 roll, pitch, yaw (rad, FRD/NED as in ATTITUDE)
    solve_us: np.ndarray
    dhat: dict  # "lin"/"ang" -> (t, values (K, 3))
    dtru: dict


@dataclass
class FlightAnalysis:
    path: str
    file_bytes: int
    records: int
    message_counts: dict
    skipped: list
    skipped_regions: int
    skipped_bytes: int
    timestamp_repairs: list
    timestamp_repairs_count: int
    start_utc: str | None
    duration_s: float | None
    duration_log_s: float | None
    time_base: str
    vehicle: dict
    service_present: bool
    sitl_truth_present: bool
    position_source: str | None
    position_samples: int
    engaged_source: str | None
    engaged_s: float | None
    engaged_samples: int
    reference_points: int
    npe_avg_m: float | None
    npe_terminal_m: float | None
    npe_summary_m: dict | None
    rmse_m: dict | None
    converge_threshold_m: float
    time_to_converge_s: float | None
    live_npe_last_m: float | None
    live_npe_avg_m: float | None
    setpoints: int
    setpoint_types: dict
    setpoint_rate_hz: float | None
    setpoint_rate_log_hz: float | None
    setpoint_max_gap_ms: float | None
    setpoint_jitter_ms: float | None
    setpoint_interval_ms: dict | None
    setpoint_gaps: list
    latency_ms: dict | None
    step_latency_us: dict | None
    solve_us: dict | None
    iterations: dict | None
    warm_start: dict | None
    qp_status: dict | None
    observer_rmse: dict | None
    clock_ratio: float | None
    attitude_samples: int
    state_rate_hz: float | None
    state_max_gap_ms: float | None
    state_max_gap_log_ms: float | None
    events: list
    unavailable: dict
    notes: list = field(default_factory=list)
    log_format: str = "tlog"               # "tlog", "ulog" or "dataflash"
    reference_source: str | None = None    # what the reference points are (REF_NED, trajectory_setpoint...)
    series: FlightSeries | None = field(default=None, repr=False)

    def to_dict(self) -> dict:
        d = {k: v for k, v in asdict(self).items() if k != "series"}
        return _clean(d)

    def to_json(self, indent: int | None = 2) -> str:
        return json.dumps(self.to_dict(), indent=indent, allow_nan=False)


def _clean(o):
    if isinstance(o, dict):
        return {str(k): _clean(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_clean(v) for v in o]
    if isinstance(o, np.ndarray):
        return _clean(o.tolist())
    if isinstance(o, np.integer | np.bool_):
        return o.item()
    if isinstance(o, float | np.floating):
        f = float(o)
        return f if math.isfinite(f) else None
    return o


def _ps(values, scale=1.0):
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    return rm_metrics.percentile_summary(v, scale) if v.size else None


def _src_str(src) -> str:
    s = int(src)
    return f"{s >> 8}:{s & 0xFF}"


def mode_name(custom_mode: int, autopilot: int, vtype: int = 2) -> str:
    """The mode's name (:mod:`roam_mav.modes`); an ArduPilot vehicle other than a copter by
    pymavlink's table for its type."""
    kind = modes.kind_of(autopilot)
    if kind == modes.ARDUPILOT and int(vtype) not in modes.ARDUCOPTER_TYPES:
        from pymavlink import mavutil

        cm = int(custom_mode)
        return (mavutil.mode_mapping_bynumber(int(vtype)) or {}).get(cm, f"MODE{cm}")
    return modes.mode_name(kind, custom_mode)


ECHO_LOOKBACK_US = 1.5e6   # a switch shows at the next heartbeat (1 Hz): look back this far
ECHO_MATCH_US = 0.5e6      # an echo is ours if a setpoint we sent this recently had its thrust


def _cut_at_foreign_echo(engaged, t_pos_us, sp_t, sp_thrust, echo_t, echo_thrust):
    """End each engaged stretch where the autopilot stopped flying our setpoints: at the first
    ATTITUDE_TARGET (its echo of the setpoint it flies) whose thrust none of our recent
    SET_ATTITUDE_TARGETs had, when every echo from there to the stretch's end is foreign. The
    engaged flag itself (RM_FS, or the autopilot's mode) changes only at the heartbeat that
    shows the pilot's switch, up to a second later. Returns (engaged, [seconds cut])."""
    engaged = engaged.copy()
    cuts = []
    if not len(echo_t) or not len(sp_t) or not len(engaged):
        return engaged, cuts
    order = np.argsort(sp_t, kind="stable")
    sp_t, sp_thrust = sp_t[order], sp_thrust[order]
    ends = np.nonzero(engaged[:-1] & ~engaged[1:])[0] + 1  # first sample after a stretch
    for i in ends:
        t_end = t_pos_us[i]
        w = np.nonzero((echo_t > t_end - ECHO_LOOKBACK_US) & (echo_t <= t_end))[0]
        if not len(w):
            continue
        ours = np.zeros(len(w), bool)
        for k, j in enumerate(w):
            lo, hi = np.searchsorted(sp_t, [echo_t[j] - ECHO_MATCH_US, echo_t[j]], side="right")
            ours[k] = bool(np.any(sp_thrust[lo:hi] == echo_thrust[j]))
        if ours.all() or not ours.any():
            continue  # no change of hands seen in the window
        last_ours = np.nonzero(ours)[0][-1]
        if last_ours == len(w) - 1:
            continue  # ours again at the end: a stray echo, no switch
        t_cut = echo_t[w[last_ours + 1]]
        stretch = (t_pos_us >= t_cut) & (t_pos_us < t_end) & engaged
        if stretch.any():
            engaged[stretch] = False
            cuts.append(float((t_end - t_cut) * 1e-6))
    return engaged, cuts


def _drop_stretches_without_setpoints(engaged, t_pos_us, sp_t):
    """Engaged by the autopilot's mode alone, in a log with our setpoints: a stretch in which we
    sent none was not flown by us (ArduPilot's GUIDED, which takes attitude targets, also flies
    its own takeoff). A log without any setpoint (the link they went on not recorded) is left
    as it is. Returns (engaged, number of stretches dropped)."""
    engaged = engaged.copy()
    if not len(engaged) or not len(sp_t):
        return engaged, 0
    sp_t = np.sort(sp_t)
    edges = np.diff(np.concatenate(([0], engaged.astype(np.int8), [0])))
    starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
    dropped = 0
    for a, b in zip(starts, ends, strict=True):
        lo, hi = np.searchsorted(sp_t, [t_pos_us[a], t_pos_us[b - 1]], side="left")
        if hi <= lo:
            engaged[a:b] = False
            dropped += 1
    return engaged, dropped


def _is_engaged_mode(custom_mode: int, autopilot: int, vtype: int) -> bool:
    kind = modes.kind_of(autopilot)
    if kind == modes.ARDUPILOT and int(vtype) not in modes.ARDUCOPTER_TYPES:
        return mode_name(custom_mode, autopilot, vtype) == "GUIDED"
    return modes.is_engaged(kind, custom_mode)


def _step_lookup(t_knots, values, tq, default=np.nan):
    """Value of the step function (last knot at or before tq)."""
    if len(t_knots) == 0:
        return np.full(len(tq), default)
    idx = np.searchsorted(t_knots, tq, side="right") - 1
    out = np.where(idx >= 0, np.asarray(values)[np.clip(idx, 0, None)], default)
    return out


def _fs_per_sample(t_fs, v_fs, t_pos):
    """RM_FS of the step each position sample triggered: the first RM_FS logged after the
    sample and before the next one; failing that (RM_FS logged on change only), the last RM_FS
    logged before it; -1 before the first RM_FS."""
    out = _step_lookup(t_fs, v_fs, t_pos, -1.0)
    if len(t_fs) and len(t_pos):
        j = np.searchsorted(t_fs, t_pos, side="left")
        t_next = np.append(t_pos[1:], np.inf)
        ok = j < len(t_fs)
        jj = np.clip(j, 0, len(t_fs) - 1)
        ok &= t_fs[jj] < t_next
        out = np.where(ok, v_fs[jj], out)
    return out


def _sorted(a: np.ndarray) -> np.ndarray:
    """Rows sorted by column 0 (tlogs are in time order; repaired ones might not be)."""
    if len(a) > 1 and np.any(np.diff(a[:, 0]) < 0):
        return a[np.argsort(a[:, 0], kind="stable")]
    return a


# ------------------------------------------------------------------------------------------
def analyze_tlog(
    path,
    converge_threshold_m: float = DEFAULT_CONVERGE_M,
    progress: bool | None = None,
    keep_series: bool = True,
) -> FlightAnalysis:
    """Analyse one tlog. ``progress``: True/False, or None = a bar for files over 20 MB on a
    terminal. Raises :class:`roam_mav.analyze.TlogError` if the file is not a tlog."""
    path = os.fspath(path)
    size = os.path.getsize(path)
    bar = None
    cb = None
    if progress or (progress is None and size > 20_000_000):
        from tqdm import tqdm

        bar = tqdm(
            total=size,
            unit="B",
            unit_scale=True,
            desc=os.path.basename(path),
            disable=None if progress is None else False,
            leave=False,
        )
        cb = bar.update
    try:
        streams, rep = extract(path, progress=cb)
    finally:
        if bar is not None:
            bar.close()
    return analyze_streams(streams, rep, converge_threshold_m, keep_series)


# ------------------------------------------------------------------------------------------
# the sections: each a function of the decoded streams (and of the sections before it),
# returning its figures with its own notes and reasons for what the log cannot tell; the
# report is their concatenation in this order (vehicle, trajectory, engagement, tracking,
# setpoints, latency, solver, observer, events, read)
US = 1e-6


@dataclass
class Section:
    notes: list = field(default_factory=list, kw_only=True)
    unavailable: dict = field(default_factory=dict, kw_only=True)


@dataclass
class Clock:
    """Log time (us since the epoch) -> report time (s since the first record), on the log's
    clock, or on the vehicle's (``knots``: log time -> time_boot_ms in us, a step function)."""

    t0_us: float
    knots: tuple[np.ndarray, np.ndarray] | None = None

    def tb(self, t):
        """log time (us) -> the time base (us)"""
        if self.knots is None:
            return np.asarray(t, float)
        # a record takes the vehicle time of the newest state logged at or before it (in
        # lockstep the setpoint answering a state belongs to that state's period); before
        # the first state, the first state's: the vehicle's clock does not run before it
        # is stepped, so the wall time before it (the service's start, the warm-up) is no
        # vehicle time at all (extrapolated with the clock ratio it made a 14 s flight
        # last 19.5 s and moved every event by ~6 s)
        kx, ky = self.knots
        t = np.atleast_1d(np.asarray(t, float))
        idx = np.searchsorted(kx, t, side="right") - 1
        return ky[np.clip(idx, 0, None)].copy()

    def rel(self, t):
        tb0 = float(np.asarray(self.tb(self.t0_us)).reshape(-1)[0])
        r = (self.tb(t) - tb0) * US
        return float(r.reshape(-1)[0]) if np.ndim(t) == 0 else r


@dataclass
class VehicleSection(Section):
    vehicle: dict
    ap_src: float | None
    ap_hb: np.ndarray  # the autopilot's heartbeats (rows of Streams.heartbeats)
    service_hb: bool   # a heartbeat of an onboard controller (the service) in the log


def vehicle_section(s: Streams) -> VehicleSection:
    """The autopilot: the source of the vehicle heartbeats (system 1 component 1 if there,
    else the commonest), its MAV_AUTOPILOT and MAV_TYPE."""
    hb = _sorted(s.heartbeats)
    vehicle = {"autopilot_source": None, "autopilot": None, "type": None}
    ap_src = None
    ap_hb = np.zeros((0, 7))
    if len(hb):
        cand = hb[(hb[:, 4] != MAV_AUTOPILOT_INVALID) & ~np.isin(hb[:, 3], list(NON_VEHICLE_TYPES))]
        if len(cand):
            srcs, cnt = np.unique(cand[:, 1], return_counts=True)
            ap_src = 0x0101 if 0x0101 in srcs else srcs[np.argmax(cnt)]
            ap_hb = cand[cand[:, 1] == ap_src]
            vehicle = {
                "autopilot_source": _src_str(ap_src),
                "autopilot": int(ap_hb[0, 4]),
                "type": int(ap_hb[0, 3]),
            }
    service_hb = bool(len(hb) and np.any(hb[:, 3] == 18))
    return VehicleSection(vehicle=vehicle, ap_src=ap_src, ap_hb=ap_hb, service_hb=service_hb)


@dataclass
class TrajectorySection(Section):
    position_source: str | None
    local_frame: bool      # positions in local NED, the frame of REF_NED
    t_pos_us: np.ndarray   # log time of each position sample
    pos: np.ndarray        # N, 3
    clock_ratio: float | None
    time_base: str         # "log" or "vehicle"
    clock: Clock
    att: np.ndarray        # the autopilot's ATTITUDE rows
    state_rate_hz: float | None
    state_max_gap_ms: float | None
    state_max_gap_log_ms: float | None


def trajectory_section(s: Streams, veh: VehicleSection, t0_us: float) -> TrajectorySection:
    """Positions (LOCAL_POSITION_NED, else local ODOMETRY, else GLOBAL_POSITION_INT about
    the first fix, roam_mav.frames' projection), the time base (the vehicle's clock when it ran
    over 5 % off the log's), the attitude and the state stream's rate and gaps."""
    notes: list[str] = []
    unavailable: dict[str, str] = {}
    ap_src = veh.ap_src
    # LOCAL_POSITION_NED, else ODOMETRY in a local NED/FRD frame (same columns), both in the
    # frame of REF_NED; else GLOBAL_POSITION_INT (trajectory only)
    local_name = "LOCAL_POSITION_NED" if len(s.lpn) or not len(s.odom) else "ODOMETRY"
    lpn = _sorted(s.lpn if local_name == "LOCAL_POSITION_NED" else s.odom)
    position_source = None
    local_frame = False
    if len(lpn):
        srcs, cnt = np.unique(lpn[:, 1], return_counts=True)
        src = ap_src if (ap_src is not None and ap_src in srcs) else srcs[np.argmax(cnt)]
        if len(srcs) > 1:
            notes.append(f"{local_name} from {len(srcs)} sources; using {_src_str(src)}")
        if len(srcs) > 1:  # no copy in the usual single-source case
            lpn = lpn[lpn[:, 1] == src]
        t_pos_us = lpn[:, 0]
        pos = lpn[:, 3:6]
        boot_ms = lpn[:, 2]
        position_source = f"{local_name} from {_src_str(src)}"
        local_frame = True
    elif len(s.gpi):
        g = _sorted(s.gpi)
        srcs, cnt = np.unique(g[:, 1], return_counts=True)
        src = ap_src if (ap_src is not None and ap_src in srcs) else srcs[np.argmax(cnt)]
        g = g[g[:, 1] == src]
        lat, lon = g[:, 3] * 1e-7, g[:, 4] * 1e-7
        n_, e_ = frames.global_to_ne(lat, lon, lat[0], lon[0])
        pos = np.column_stack([n_, e_, -g[:, 6] * 1e-3])
        t_pos_us = g[:, 0]
        boot_ms = g[:, 2]
        position_source = f"GLOBAL_POSITION_INT from {_src_str(src)} (about the first fix)"
        notes.append(
            "no LOCAL_POSITION_NED: trajectory from GLOBAL_POSITION_INT; a REF_NED "
            "reference would be in a different frame, so no NPE against it"
        )
    else:
        t_pos_us = np.zeros(0)
        pos = np.zeros((0, 3))
        boot_ms = np.zeros(0)
        unavailable["trajectory"] = "no LOCAL_POSITION_NED or GLOBAL_POSITION_INT in the log"

    clock_ratio = None
    if len(t_pos_us) > 10 and np.all(np.diff(boot_ms) >= 0) and t_pos_us[-1] > t_pos_us[0]:
        clock_ratio = float((boot_ms[-1] - boot_ms[0]) * 1e3 / (t_pos_us[-1] - t_pos_us[0]))
    time_base = "log"
    clock = Clock(float(t0_us))
    if clock_ratio is not None and abs(clock_ratio - 1) > 0.05 and clock_ratio > 0:
        time_base = "vehicle"
        notes.append(
            f"vehicle clock ran at {clock_ratio:.2f}x the log clock (lockstep simulation?): times, "
            "durations and rates are in vehicle time (each record at the time_boot_ms of the newest "
            "position sample before it); latencies stay in log time"
        )
        keep = np.r_[True, (np.diff(t_pos_us) > 0) & (np.diff(boot_ms) > 0)]
        clock = Clock(float(t0_us), (t_pos_us[keep], boot_ms[keep] * 1e3))

    att = _sorted(s.att)
    if len(att):
        srcs, cnt = np.unique(att[:, 1], return_counts=True)
        asrc = ap_src if (ap_src is not None and ap_src in srcs) else srcs[np.argmax(cnt)]
        if len(srcs) > 1:
            att = att[att[:, 1] == asrc]

    state_rate = state_gap = state_gap_log = None
    if len(t_pos_us) >= 2 and t_pos_us[-1] > t_pos_us[0]:
        tpb = clock.tb(t_pos_us)
        if tpb[-1] > tpb[0]:
            state_rate = float((len(tpb) - 1) / ((tpb[-1] - tpb[0]) * US))
        state_gap = float(np.max(np.diff(tpb)) * 1e-3)
        state_gap_log = float(np.max(np.diff(t_pos_us)) * 1e-3)
    return TrajectorySection(
        position_source=position_source, local_frame=local_frame, t_pos_us=t_pos_us, pos=pos,
        clock_ratio=clock_ratio, time_base=time_base, clock=clock, att=att, state_rate_hz=state_rate,
        state_max_gap_ms=state_gap, state_max_gap_log_ms=state_gap_log, notes=notes,
        unavailable=unavailable)


@dataclass
class EngagementSection(Section):
    engaged: np.ndarray  # bool per position sample
    source: str
    engaged_s: float | None
    samples: int


def engagement_section(s: Streams, veh: VehicleSection, traj: TrajectorySection) -> EngagementSection:
    """Which position samples were flown by the controller: RM_FS == engaged, else the
    autopilot's mode, else all; each stretch ended at the autopilot's first foreign echo."""
    notes: list[str] = []
    t_pos_us, ap_hb = traj.t_pos_us, veh.ap_hb
    fs = _sorted(s.nvf[tm.FAILSAFE])
    if len(fs):
        engaged = _fs_per_sample(fs[:, 0], fs[:, 3], t_pos_us) == ENGAGED
        engaged_source = "RM_FS == engaged"
    elif len(ap_hb):
        em = np.array([_is_engaged_mode(cm, ap, ty) for cm, ap, ty in ap_hb[:, [2, 4, 3]]], bool)
        engaged = _step_lookup(ap_hb[:, 0], em.astype(float), t_pos_us, 0.0) > 0.5
        engaged_source = "autopilot mode OFFBOARD/GUIDED/GUIDED_NOGPS (no RM_FS in the log)"
    else:
        engaged = np.ones(len(t_pos_us), bool)
        engaged_source = "all samples (no RM_FS and no autopilot heartbeat in the log)"
    if len(fs) or len(ap_hb):
        sp82 = s.setpoints[s.setpoints[:, 2] == 82] if len(s.setpoints) else s.setpoints
        if not len(fs):
            engaged, dropped = _drop_stretches_without_setpoints(engaged, t_pos_us, sp82[:, 0])
            if dropped:
                notes.append(f"{dropped} stretch(es) in an engaged mode without a setpoint of "
                             "ours left out (the autopilot flew itself, e.g. a GUIDED takeoff)")
        engaged, cuts = _cut_at_foreign_echo(engaged, t_pos_us, sp82[:, 0], sp82[:, 3],
                                             s.echo[:, 0], s.echo[:, 3])
        for lead_s in cuts:
            notes.append(f"engagement ended at the autopilot's first ATTITUDE_TARGET that was not "
                         f"ours, {lead_s:.2f} s before the engaged window's own end (a pilot's "
                         "switch, seen at the next 1 Hz heartbeat)")
    n_eng = int(engaged.sum())
    engaged_s = None
    if len(t_pos_us) > 1:
        both = engaged[:-1] & engaged[1:]
        engaged_s = float(np.sum(np.diff(traj.clock.tb(t_pos_us))[both]) * US)
    if len(t_pos_us) and n_eng == 0:
        notes.append(f"the controller was never engaged ({engaged_source})")
    return EngagementSection(engaged=engaged, source=engaged_source, engaged_s=engaged_s,
                             samples=n_eng, notes=notes)


@dataclass
class TrackingSection(Section):
    ref: np.ndarray  # REF_NED rows, sorted
    npe_avg_m: float | None
    npe_terminal_m: float | None
    npe_summary_m: dict | None
    rmse_m: dict | None
    time_to_converge_s: float | None
    t_npe: np.ndarray
    npe: np.ndarray
    axis_err: np.ndarray
    t_axis_err: np.ndarray
    live_npe_last_m: float | None
    live_npe_avg_m: float | None


def tracking_section(s: Streams, traj: TrajectorySection, eng: EngagementSection,
                     converge_threshold_m: float = DEFAULT_CONVERGE_M) -> TrackingSection:
    """NPE of the engaged samples against the REF_NED polyline, per-axis RMSE against the
    reference at the sample's time, time to converge; the service's own RM_NPE."""
    unavailable: dict[str, str] = {}
    t_pos_us, pos, engaged, n_eng = traj.t_pos_us, traj.pos, eng.engaged, eng.samples
    rel = traj.clock.rel
    ref = _sorted(s.dv[tm.REF_NED])
    ref_pts = ref[:, 3:6]
    npe_avg = npe_term = npe_sum = rmse = ttc = None
    t_npe = np.zeros(0)
    npe = np.zeros(0)
    axis_err = np.zeros((0, 3))
    t_axis = np.zeros(0)
    if not len(ref):
        unavailable["npe"] = "no REF_NED reference in the log"
    elif not traj.local_frame:
        unavailable["npe"] = "no LOCAL_POSITION_NED or local ODOMETRY (REF_NED is in local NED)"
    elif n_eng == 0:
        unavailable["npe"] = f"no position samples while engaged ({eng.source})"
    else:
        r = npe_from_samples(pos[engaged], ref_pts)
        npe = r.errors
        t_npe = rel(t_pos_us[engaged])
        npe_avg, npe_term = r.avg_m, r.terminal_m
        npe_sum = _ps(npe)
        ttc = rm_metrics.time_to_converge(t_npe - t_npe[0], npe, converge_threshold_m)
        if ttc is None:
            unavailable["time_to_converge"] = f"the error never stayed within {converge_threshold_m} m"
        tr = ref[:, 0]
        te = t_pos_us[engaged]
        inside = (te >= tr[0]) & (te <= tr[-1])
        if inside.sum() and len(ref) > 1:
            pe = pos[engaged][inside]
            rt = np.column_stack([np.interp(te[inside], tr, ref_pts[:, k]) for k in range(3)])
            axis_err = pe - rt
            t_axis = rel(te[inside])
            v = rm_metrics.rmse(pe, rt)
            rmse = {
                "n": float(v[0]),
                "e": float(v[1]),
                "d": float(v[2]),
                "total": float(np.sqrt(np.mean(np.sum(axis_err**2, axis=1)))),
            }
        else:
            unavailable["rmse"] = "no engaged sample inside the reference's time span"
    if npe_avg is None:
        unavailable.setdefault("time_to_converge", "no NPE")
        unavailable.setdefault("rmse", unavailable.get("npe", "no NPE"))

    fs = _sorted(s.nvf[tm.FAILSAFE])
    live = _sorted(s.nvf[tm.NPE])
    live_last = live_avg = None
    if len(live):
        live_last = float(live[-1, 3])
        if len(fs):  # RM_FS precedes RM_NPE in each batch of internals
            sel = _step_lookup(fs[:, 0], fs[:, 3], live[:, 0], -1.0) == ENGAGED
        else:
            sel = np.ones(len(live), bool)
        if sel.any():
            live_avg = float(np.mean(live[sel, 3]))
    if live_last is None:
        unavailable["live_npe"] = "no RM_NPE in the log"
    return TrackingSection(
        ref=ref, npe_avg_m=npe_avg, npe_terminal_m=npe_term, npe_summary_m=npe_sum, rmse_m=rmse,
        time_to_converge_s=ttc, t_npe=t_npe, npe=npe, axis_err=axis_err, t_axis_err=t_axis,
        live_npe_last_m=live_last, live_npe_avg_m=live_avg, unavailable=unavailable)


SETPOINT_NAMES = {
    82: "SET_ATTITUDE_TARGET",
    84: "SET_POSITION_TARGET_LOCAL_NED",
    86: "SET_POSITION_TARGET_GLOBAL_INT",
    139: "SET_ACTUATOR_CONTROL_TARGET",
}
MAX_GAPS = 20


@dataclass
class SetpointSection(Section):
    t_us: np.ndarray  # log time of each setpoint, sorted
    types: dict
    rate_hz: float | None
    rate_log_hz: float | None
    max_gap_ms: float | None
    jitter_ms: float | None
    interval_ms: dict | None
    gaps: list


def setpoints_section(s: Streams, clock: Clock) -> SetpointSection:
    """Count per type, rate, largest gaps (over 1.5x the median interval), jitter."""
    notes: list[str] = []
    unavailable: dict[str, str] = {}
    sp = _sorted(s.setpoints)
    t_sp_us = sp[:, 0]
    sp_types = {}
    for mid in np.unique(sp[:, 2]) if len(sp) else []:
        sp_types[SETPOINT_NAMES[int(mid)]] = int(np.sum(sp[:, 2] == mid))
    rate = max_gap = jitter = interval = None
    gaps: list = []
    rate_log = None
    if len(sp) >= 2 and t_sp_us[-1] > t_sp_us[0]:
        rate_log = float((len(sp) - 1) / ((t_sp_us[-1] - t_sp_us[0]) * US))
        t_sp_b = clock.tb(t_sp_us)
        dt = np.diff(t_sp_b) * US
        rate = float((len(sp) - 1) / ((t_sp_b[-1] - t_sp_b[0]) * US))
        max_gap = float(dt.max() * 1e3)
        jitter = float(np.std(dt) * 1e3)
        interval = _ps(dt, 1e3)
        med = float(np.median(dt))
        big = np.nonzero(dt > 1.5 * med)[0]
        order = big[np.argsort(-dt[big])][:MAX_GAPS]
        gaps = [{"t_s": float(clock.rel(t_sp_us[k])), "gap_ms": float(dt[k] * 1e3)} for k in sorted(order)]
        if len(big) > MAX_GAPS:
            notes.append(
                f"{len(big)} setpoint gaps over {1.5 * med * 1e3:.0f} ms; {MAX_GAPS} largest listed"
            )
    else:
        unavailable["setpoint_rate"] = (
            "fewer than two setpoint messages in the log"
            if len(sp) < 2
            else "the setpoints' timestamps do not advance"
        )
    return SetpointSection(t_us=t_sp_us, types=sp_types, rate_hz=rate, rate_log_hz=rate_log,
                           max_gap_ms=max_gap, jitter_ms=jitter, interval_ms=interval, gaps=gaps,
                           notes=notes, unavailable=unavailable)


@dataclass
class LatencySection(Section):
    latency_ms: dict | None


def latency_section(s: Streams, traj: TrajectorySection) -> LatencySection:
    """For each setpoint, the age of the newest local position logged before it (log clock)."""
    unavailable: dict[str, str] = {}
    t_sp_us = _sorted(s.setpoints)[:, 0]
    t_pos_us = traj.t_pos_us
    latency = None
    if len(t_sp_us) and len(t_pos_us) and traj.local_frame:
        idx = np.searchsorted(t_pos_us, t_sp_us, side="right") - 1
        ok = idx >= 0
        if ok.any():
            latency = _ps((t_sp_us[ok] - t_pos_us[idx[ok]]), 1e-3)
    if latency is None:
        unavailable["latency"] = "needs both local positions and setpoints in the log"
    return LatencySection(latency_ms=latency, unavailable=unavailable)


@dataclass
class SolverSection(Section):
    step_latency_us: dict | None
    solve_us: dict | None
    iterations: dict | None
    warm_start: dict | None
    qp_status: dict | None
    solve_series: np.ndarray  # RM_SOLVEUS values in log order (the plot)
    service_present: bool


def solver_section(s: Streams, veh: VehicleSection) -> SolverSection:
    """The service's internals: step latency, solve time, iterations, warm start, QP status."""
    unavailable: dict[str, str] = {}

    def nv(name):
        return _sorted(s.nvf[name])[:, 3]

    def counts(name, table):
        v = nv(name)
        if not len(v):
            return None
        vals, cnt = np.unique(v, return_counts=True)
        return {table.get(int(x), f"code_{x:g}"): int(c) for x, c in zip(vals, cnt, strict=True)}

    step_us = _ps(nv(tm.STEP_US))
    solve = _ps(nv(tm.SOLVE_US))
    iters = _ps(nv(tm.ITERS))
    ws = counts(tm.WARM_START, WS_NAMES)
    qp = counts(tm.QP_STATUS, QP_NAMES)
    for key, val, name in (
        ("step_latency", step_us, tm.STEP_US),
        ("solve_time", solve, tm.SOLVE_US),
        ("iterations", iters, tm.ITERS),
        ("warm_start", ws, tm.WARM_START),
        ("qp_status", qp, tm.QP_STATUS),
    ):
        if val is None:
            unavailable[key] = f"no {name} in the log"
    service_present = veh.service_hb or any(len(s.nvf[n]) for n in s.nvf) or len(s.dv[tm.REF_NED]) > 0
    return SolverSection(step_latency_us=step_us, solve_us=solve, iterations=iters, warm_start=ws,
                         qp_status=qp, solve_series=nv(tm.SOLVE_US), service_present=bool(service_present),
                         unavailable=unavailable)


@dataclass
class ObserverSection(Section):
    observer_rmse: dict | None
    dhat: dict  # "lin"/"ang" -> (t, values (K, 3))
    dtru: dict
    truth_present: bool


def observer_section(s: Streams, clock: Clock) -> ObserverSection:
    """DHAT_* minus DTRU_* (SITL truth) at the estimate's vehicle time, per channel."""
    unavailable: dict[str, str] = {}
    rel = clock.rel
    obs = {}
    dhat_series, dtru_series = {}, {}
    truth_present = bool(len(s.dv[tm.DTRU_LIN]) or len(s.dv[tm.DTRU_ANG]))
    for ch, hn, tn in (("lin", tm.DHAT_LIN, tm.DTRU_LIN), ("ang", tm.DHAT_ANG, tm.DTRU_ANG)):
        h = _sorted(s.dv[hn])
        tr_ = s.dv[tn]
        if len(h):
            dhat_series[ch] = (rel(h[:, 0]), h[:, 3:6])
        if len(tr_):
            trs = tr_[np.argsort(tr_[:, 2], kind="stable")]
            dtru_series[ch] = (rel(tr_[:, 0]), tr_[:, 3:6])
        if len(h) and len(tr_) > 1:
            tv = trs[:, 2]
            hv = h[:, 2]
            inside = (hv >= tv[0]) & (hv <= tv[-1])
            if inside.any():
                truth_at = np.column_stack([np.interp(hv[inside], tv, trs[:, 3 + k]) for k in range(3)])
                v = rm_metrics.rmse(h[inside, 3:6], truth_at)
                obs[ch] = {
                    "per_channel": [float(x) for x in v],
                    "total": float(np.sqrt(np.mean((h[inside, 3:6] - truth_at) ** 2))),
                    "n": int(inside.sum()),
                }
    observer = obs or None
    if observer is None:
        unavailable["observer_rmse"] = (
            "no DHAT_* estimate in the log"
            if not dhat_series
            else "no DTRU_* ground truth in the log (SITL only)"
        )
    return ObserverSection(observer_rmse=observer, dhat=dhat_series, dtru=dtru_series,
                           truth_present=truth_present, unavailable=unavailable)


@dataclass
class EventsSection(Section):
    events: list


def events_section(s: Streams, veh: VehicleSection, clock: Clock) -> EventsSection:
    """Mode changes, arming, system status, the service's RM_FS changes, STATUSTEXT; in time
    order."""
    notes: list[str] = []
    events = []

    def ev(t_us, kind, text, src=None, **extra):
        e = {"t_s": float(clock.rel(t_us)), "type": kind, "text": text}
        if src is not None:
            e["source"] = _src_str(src)
        e.update(extra)
        events.append(e)

    prev_mode = prev_arm = prev_state = None
    for row in veh.ap_hb:
        t, src, cm, ty, ap, bm, st = row
        name = mode_name(cm, int(ap), int(ty))
        armed = bool(int(bm) & 128)
        if name != prev_mode:
            ev(t, "mode", name if prev_mode is None else f"{prev_mode} -> {name}", src, mode=name)
        if armed != prev_arm:
            if prev_arm is not None or armed:
                ev(t, "arming", "armed" if armed else "disarmed", src)
        if st != prev_state and prev_state is not None:
            kind = "failsafe" if st >= 5 else "status"
            ev(
                t,
                kind,
                f"system status {STATE_NAMES.get(int(prev_state), prev_state)} -> "
                f"{STATE_NAMES.get(int(st), st)}",
                src,
            )
        prev_mode, prev_arm, prev_state = name, armed, st
    fs = _sorted(s.nvf[tm.FAILSAFE])
    prev = None
    change = np.nonzero(np.diff(fs[:, 3], prepend=np.nan) != 0)[0] if len(fs) else []
    for t, src, _tb, v in fs[change]:
        if v != prev:
            name = FS_NAMES.get(int(v), f"code_{v:g}")
            kind = ("failsafe" if int(v) in FS_FAILSAFE else
                    "override" if int(v) in FS_OVERRIDE else "service")
            ev(
                t,
                kind,
                f"service: {name}" if prev is None else f"service: {FS_NAMES.get(int(prev), prev)} -> {name}",
                src,
            )
            prev = v
    for t, src, sev, text in s.statustext:
        ev(t, "statustext", text, src, severity=SEVERITY[sev] if 0 <= sev < 8 else str(sev))
    if s.statustext_dropped:
        notes.append(f"{s.statustext_dropped} further STATUSTEXT messages not listed")
    events.sort(key=lambda e: e["t_s"])
    return EventsSection(events=events, notes=notes)


@dataclass
class ReadSection(Section):
    start_utc: str | None
    duration_s: float | None
    duration_log_s: float | None


def read_section(rep: ScanReport, clock: Clock) -> ReadSection:
    """What the reader skipped or repaired; the start time and the durations."""
    notes: list[str] = []
    unavailable: dict[str, str] = {}
    t0 = float(rep.first_t_us)
    if rep.skipped_regions:
        notes.append(f"skipped {rep.skipped_bytes} damaged bytes in {rep.skipped_regions} region(s)")
    if rep.timestamp_repairs_count:
        notes.append(
            f"{rep.timestamp_repairs_count} record(s) with a damaged timestamp kept with the previous one"
        )
    if rep.unknown_ids:
        notes.append(f"message ids unknown to the dialect: {sorted(rep.unknown_ids)}")
    start = (
        _dt.datetime.fromtimestamp(t0 * US, _dt.UTC).isoformat().replace("+00:00", "Z")
        if 0 <= t0 * US < 4e9 and not rep.boot_clock
        else None
    )
    if rep.boot_clock:
        unavailable["start_utc"] = "the log's times are the autopilot's boot clock, not UTC"
    duration_s = float(clock.rel(float(rep.last_t_us)))
    duration_s = duration_s if duration_s >= 0 else None
    duration_log_s = float((rep.last_t_us - rep.first_t_us) * US)
    if duration_log_s < 0:
        notes.append(f"the log's clock ends {-duration_log_s:.3f} s before it starts (the host "
                     "clock stepped back): no log-clock duration")
        unavailable["duration_log"] = "the log's clock stepped back"
        duration_log_s = None
    return ReadSection(start_utc=start, duration_s=duration_s, duration_log_s=duration_log_s,
                       notes=notes, unavailable=unavailable)


def analyze_streams(
    s: Streams, rep: ScanReport, converge_threshold_m: float = DEFAULT_CONVERGE_M, keep_series: bool = True,
    absent: dict[str, str] | None = None,
) -> FlightAnalysis:
    """The report of decoded streams: the sections in order, their notes and reasons joined.
    ``absent``: reasons that replace the sections' own (worded for tlogs) for what a log of
    another format cannot hold at all."""
    veh = vehicle_section(s)
    traj = trajectory_section(s, veh, rep.first_t_us)
    clock = traj.clock
    eng = engagement_section(s, veh, traj)
    trk = tracking_section(s, traj, eng, converge_threshold_m)
    spt = setpoints_section(s, clock)
    lat = latency_section(s, traj)
    sol = solver_section(s, veh)
    obs = observer_section(s, clock)
    evs = events_section(s, veh, clock)
    red = read_section(rep, clock)
    notes: list[str] = []
    unavailable: dict[str, str] = {}
    for sec in (veh, traj, eng, trk, spt, lat, sol, obs, evs, red):
        notes += sec.notes
        unavailable.update(sec.unavailable)
    for k, why in (absent or {}).items():
        if k in unavailable:
            unavailable[k] = why
    series = None
    if keep_series:
        series = FlightSeries(
            t_pos=clock.rel(traj.t_pos_us),
            pos=traj.pos,
            engaged=eng.engaged,
            t_ref=clock.rel(trk.ref[:, 0]),
            ref=trk.ref[:, 3:6],
            t_npe=trk.t_npe,
            npe=trk.npe,
            axis_err=trk.axis_err,
            t_axis_err=trk.t_axis_err,
            t_setpoints=clock.rel(spt.t_us),
            t_att=clock.rel(traj.att[:, 0]),
            att=traj.att[:, 3:6],
            solve_us=sol.solve_series,
            dhat=obs.dhat,
            dtru=obs.dtru,
        )
    return FlightAnalysis(
        path=rep.path,
        file_bytes=rep.file_bytes,
        records=rep.records,
        message_counts=rep.message_counts(),
        skipped=[k.to_dict() for k in rep.skipped],
        skipped_regions=rep.skipped_regions,
        skipped_bytes=rep.skipped_bytes,
        timestamp_repairs=rep.timestamp_repairs,
        timestamp_repairs_count=rep.timestamp_repairs_count,
        start_utc=red.start_utc,
        duration_s=red.duration_s,
        duration_log_s=red.duration_log_s,
        time_base=traj.time_base,
        vehicle=veh.vehicle,
        service_present=sol.service_present,
        sitl_truth_present=obs.truth_present,
        position_source=traj.position_source,
        position_samples=len(traj.t_pos_us),
        engaged_source=eng.source,
        engaged_s=eng.engaged_s,
        engaged_samples=eng.samples,
        reference_points=len(trk.ref),
        npe_avg_m=trk.npe_avg_m,
        npe_terminal_m=trk.npe_terminal_m,
        npe_summary_m=trk.npe_summary_m,
        rmse_m=trk.rmse_m,
        converge_threshold_m=converge_threshold_m,
        time_to_converge_s=trk.time_to_converge_s,
        live_npe_last_m=trk.live_npe_last_m,
        live_npe_avg_m=trk.live_npe_avg_m,
        setpoints=len(spt.t_us),
        setpoint_types=spt.types,
        setpoint_rate_hz=spt.rate_hz,
        setpoint_rate_log_hz=spt.rate_log_hz,
        setpoint_max_gap_ms=spt.max_gap_ms,
        setpoint_jitter_ms=spt.jitter_ms,
        setpoint_interval_ms=spt.interval_ms,
        setpoint_gaps=spt.gaps,
        latency_ms=lat.latency_ms,
        step_latency_us=sol.step_latency_us,
        solve_us=sol.solve_us,
        iterations=sol.iterations,
        warm_start=sol.warm_start,
        qp_status=sol.qp_status,
        observer_rmse=obs.observer_rmse,
        clock_ratio=traj.clock_ratio,
        attitude_samples=len(traj.att),
        state_rate_hz=traj.state_rate_hz,
        state_max_gap_ms=traj.state_max_gap_ms,
        state_max_gap_log_ms=traj.state_max_gap_log_ms,
        events=evs.events,
        unavailable=unavailable,
        notes=notes,
        reference_source=tm.REF_NED if len(trk.ref) else None,
        series=series,
    )
