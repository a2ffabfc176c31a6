"""``roam-mav bench --suite faults``: the demo's flight under link faults, ROAM and baseline
side by side (issue 10).

    roam-mav bench --suite faults [--faults loss20,delay50ms] [--controllers roam,baseline]
                   [--duration S] [--seed N] [--json PATH] [--out DIR]

Every flight is the demo's (:class:`roam_mav.harness.demo.Flight`: ``roam-sitl --lockstep`` and
``roam-mav run`` as processes over loopback UDP, this process the ground station), with the
SITL's ``[faults.link]`` set by ``--set`` on the companion link (link 0) only; the ground
station's link stays clean. Same seed for every flight. ``clean`` is always flown: it is the
reference of every ratio.

Figures per fault and controller, from the service's tlog and its summary JSON:

* ``npe_avg_m`` / ``npe_max_m``: the analyzer's nearest-point error over the engaged samples
  (:func:`roam_mav.analyze.core.analyze_tlog`, the one NPE definition), ``ratio_to_clean`` =
  ``npe_avg_m`` over the same controller's clean flight;
* ``engaged_s`` (vehicle time, the analyzer's), ``stale_events`` (the service's counter) and
  ``phases``: how often the service entered each RM_FS phase (from the tlog);
* ``max_saturation_run_s``: the longest run, in vehicle time, of consecutive sent
  SET_ATTITUDE_TARGETs at the tilt or the thrust limit (:func:`saturation`), from the first such
  setpoint to the next sent one that is at no limit (or one control period past the last
  setpoint of the log). Limits (:func:`limits_from_config`): the service config's
  ``setpoint.tilt_max_deg`` (tilt), the controller preset's MPC input bounds on the roll and pitch
  setpoints (``mpc.u_min/u_max[1:3]``, input model ``attitude``) and on the thrust mapped to
  normalized thrust as :class:`roam_mav.service.setpoint.ThrustModel` does, tightened by the
  service's ``setpoint.thrust_min/thrust_max`` clamp. "At" a limit = within ``TOL_RAD`` (1e-3
  rad) of an angle bound or ``TOL_THRUST`` (1e-3 normalized) of a thrust bound, or beyond it.
* ``state_delivery``: LOCAL_POSITION_NED samples the service logged per SITL period over the
  vehicle-time span it saw (1.0 clean, about 1 - loss under loss): the evidence that the fault
  acted.

A flight that fails (no engagement, OFFBOARD lost, a service exit) is a row with
``status: "failed"`` and the ``reason``; whatever its tlog holds is still analysed.
This is a measuring instrument: it prints figures and the issue's must-hold checks, and never
changes a setting of the service or the controller.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from roam_mav import frames
from roam_mav import telemetry as tm
from roam_mav.harness import run_dir

DEFAULT_SERVICE_CONFIG = "service_demo"  # a preset (package data)
COMPANION_LINK = 0  # the SITL's first --link is the service's (demo.Flight.start)

# fault name -> (faults.link settings, description); the names
FAULTS: dict[str, tuple[dict, str]] = {
    "clean": ({}, "no fault"),
    "loss10": ({"loss": 0.1}, "10 % packet loss"),
    "loss20": ({"loss": 0.2}, "20 % packet loss"),
    "loss40": ({"loss": 0.4}, "40 % packet loss"),
    "delay50ms": ({"delay_s": 0.05}, "50 ms one-way delay"),
    "delay100ms": ({"delay_s": 0.1}, "100 ms one-way delay"),
    "dup_reorder": ({"duplicate": 0.2, "reorder": 0.2}, "20 % duplication + 20 % reordering"),
}
CONTROLLERS = ("roam", "baseline")

# the must-hold figures: ROAM's NPE average over its clean one at most this
RATIO_MAX = {"loss20": 2.0, "loss40": 4.0, "delay50ms": 2.0, "delay100ms": 3.0, "dup_reorder": 1.2}
SATURATION_RUN_MAX_S = 0.2

TOL_RAD = 1e-3
TOL_THRUST = 1e-3

SET_ATTITUDE_TARGET = 82
LOCAL_POSITION_NED = 32
MAV_COMP_ID_ONBOARD_COMPUTER = 191
AUTOPILOT_SRC = 0x0101  # system 1 component 1


def parse_faults(spec: str | None) -> list[str]:
    """``"loss20,delay50ms"`` -> ``["clean", "loss20", "delay50ms"]`` (clean first, always);
    None or "all": every fault. Unknown names raise ValueError listing the known ones."""
    if spec is None or spec.strip() == "all":
        return list(FAULTS)
    names = [s.strip() for s in spec.split(",") if s.strip()]
    unknown = [n for n in names if n not in FAULTS]
    if unknown:
        raise ValueError(f"unknown fault{'s' if len(unknown) > 1 else ''} {', '.join(unknown)}; "
                         f"known: {', '.join(FAULTS)}")
    if not names:
        raise ValueError(f"--faults is empty; known: {', '.join(FAULTS)}")
    return ["clean"] + [n for n in dict.fromkeys(names) if n != "clean"]


def parse_controllers(spec: str | None) -> list[str]:
    names = list(CONTROLLERS) if spec is None else [s.strip() for s in spec.split(",") if s.strip()]
    unknown = [n for n in names if n not in CONTROLLERS]
    if unknown or not names:
        raise ValueError(f"unknown controller {', '.join(unknown) or '(none given)'}; "
                         f"known: {', '.join(CONTROLLERS)}")
    return list(dict.fromkeys(names))


def sitl_supports_link_selection() -> bool:
    """Whether the SITL's fault config has ``faults.link.links`` (faults on chosen links only)."""
    from sitl.config import LinkFaultConfig

    return any(f.name == "links" for f in dataclasses.fields(LinkFaultConfig))


def sitl_args(fault: str, links_selectable: bool) -> list[str]:
    settings, _ = FAULTS[fault]
    out: list[str] = []
    for k, v in settings.items():
        out += ["--set", f"faults.link.{k}={v!r}"]
    if settings and links_selectable:
        out += ["--set", f"faults.link.links=[{COMPANION_LINK}]"]
    return out


# ------------------------------------------------------------------------------------------
# saturation
@dataclass(frozen=True)
class Limits:
    """The limits a sent setpoint can sit at, all from configuration (see the module doc)."""

    tilt_max_rad: float                       # service clamp, setpoint.tilt_max_deg
    roll_rad: tuple[float, float] | None      # MPC bounds on the roll setpoint (ENU/FLU)
    pitch_rad: tuple[float, float] | None     # MPC bounds on the pitch setpoint (ENU/FLU)
    thrust: tuple[float, float]               # normalized: tighter of MPC bound and clamp
    ts_s: float                               # control period (the run that ends the log)
    tol_rad: float = TOL_RAD
    tol_thrust: float = TOL_THRUST

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def limits_from_config(service_config: str | Path | None = None) -> Limits:
    """The service config's clamps and its controller preset's MPC input bounds."""
    from roam_mav.service.config import load_service_config

    scfg = load_service_config(str(service_config or DEFAULT_SERVICE_CONFIG))
    return limits_of(scfg.setpoint, scfg.controller_config())


def limits_of(sp, cfg) -> Limits:
    """The limits of the setpoint clamps ``sp`` (a SetpointConfig) and the MPC input bounds of
    the controller config ``cfg``."""
    from roam_mav.service.setpoint import ThrustModel

    mpc = cfg.mpc
    # the thrust map of the service's bridge (bridge.SetpointBridge: SetpointBuilder)
    thrust_max_n = sp.thrust_max_n or cfg.vehicle.thrust_max_n
    tmodel = ThrustModel(sp, thrust_max_n, cfg.vehicle.hover_thrust_n)
    trim = 0.0
    if mpc.bounds_on == "deviation":
        trim = cfg.vehicle.hover_thrust_n
    t_lo = max(sp.thrust_min, tmodel.normalized(mpc.u_min[0] + trim))
    t_hi = min(sp.thrust_max, tmodel.normalized(mpc.u_max[0] + trim))
    roll = pitch = None
    if mpc.input_model == "attitude" and mpc.bounds_on == "absolute":
        roll = (float(mpc.u_min[1]), float(mpc.u_max[1]))
        pitch = (float(mpc.u_min[2]), float(mpc.u_max[2]))
    return Limits(tilt_max_rad=math.radians(sp.tilt_max_deg), roll_rad=roll, pitch_rad=pitch,
                  thrust=(float(t_lo), float(t_hi)), ts_s=float(mpc.ts_s))


def at_limit(roll, pitch, thrust, lim: Limits) -> tuple[np.ndarray, np.ndarray]:
    """Per setpoint (ENU/FLU roll and pitch, rad; normalized thrust): (at the tilt limit, at the
    thrust limit), each within the tolerance of a bound or beyond it."""
    roll, pitch, thrust = (np.asarray(a, float) for a in (roll, pitch, thrust))
    tilt = np.array([frames.tilt_of(r, p) for r, p in zip(roll, pitch, strict=True)], float)
    tilt_sat = tilt >= lim.tilt_max_rad - lim.tol_rad
    for ang, b in ((roll, lim.roll_rad), (pitch, lim.pitch_rad)):
        if b is not None:
            tilt_sat |= (ang <= b[0] + lim.tol_rad) | (ang >= b[1] - lim.tol_rad)
    thrust_sat = (thrust <= lim.thrust[0] + lim.tol_thrust) | (thrust >= lim.thrust[1] - lim.tol_thrust)
    return tilt_sat, thrust_sat


def longest_run(t_s, sat, ts_s: float) -> tuple[float, float | None]:
    """The longest run of consecutive True in ``sat`` (setpoints in sending order at vehicle
    times ``t_s``): from its first setpoint to the next setpoint that is not saturated (one
    period ``ts_s`` past the last setpoint when the log ends saturated). (seconds, start time)."""
    t = np.asarray(t_s, float)
    s = np.asarray(sat, bool)
    if not s.any():
        return 0.0, None
    edges = np.diff(np.r_[0, s.astype(np.int8), 0])
    starts = np.nonzero(edges == 1)[0]
    ends = np.nonzero(edges == -1)[0]  # index of the first unsaturated setpoint after the run
    t_end = np.where(ends < len(t), t[np.minimum(ends, len(t) - 1)], t[-1] + ts_s)
    dur = np.round(t_end - t[starts], 9)  # vehicle times are whole milliseconds
    k = int(np.argmax(dur))
    return float(dur[k]), float(t[starts[k]])


def saturation(t_s, roll, pitch, thrust, lim: Limits) -> dict:
    """The saturation figures of a setpoint sequence (vehicle time s, ENU/FLU rad, normalized)."""
    tilt_sat, thrust_sat = at_limit(roll, pitch, thrust, lim)
    run, t0 = longest_run(t_s, tilt_sat | thrust_sat, lim.ts_s)
    run_tilt, _ = longest_run(t_s, tilt_sat, lim.ts_s)
    run_thrust, _ = longest_run(t_s, thrust_sat, lim.ts_s)
    n = len(tilt_sat)
    return {"max_saturation_run_s": run, "max_saturation_run_start_s": t0,
            "max_tilt_run_s": run_tilt, "max_thrust_run_s": run_thrust,
            "setpoints": n, "tilt_limit_setpoints": int(tilt_sat.sum()),
            "thrust_limit_setpoints": int(thrust_sat.sum()),
            "limit_fraction": float((tilt_sat | thrust_sat).mean()) if n else None}


def setpoints_from_tlog(tlog) -> dict:
    """The service's SET_ATTITUDE_TARGETs from a tlog, in log order: vehicle time (s: the
    time_boot_ms of the newest autopilot LOCAL_POSITION_NED logged at or before each, as the
    analyzer's vehicle clock), roll and pitch (ENU/FLU, rad) of ``q``, normalized thrust; and
    the position samples' vehicle times (s)."""
    from roam_mav.analyze.extract import _records
    from roam_mav.analyze.reader import scan

    rep = scan(tlog, collect=(SET_ATTITUDE_TARGET, LOCAL_POSITION_NED))
    c_sp, c_pos = rep.collected[SET_ATTITUDE_TARGET], rep.collected[LOCAL_POSITION_NED]
    sp, pos = _records(c_sp), _records(c_pos)
    t_sp = np.frombuffer(c_sp.t_us, np.int64) if len(c_sp) else np.zeros(0, np.int64)
    src_sp = np.frombuffer(c_sp.src, np.uint16) if len(c_sp) else np.zeros(0, np.uint16)
    t_pos = np.frombuffer(c_pos.t_us, np.int64) if len(c_pos) else np.zeros(0, np.int64)
    src_pos = np.frombuffer(c_pos.src, np.uint16) if len(c_pos) else np.zeros(0, np.uint16)
    mine = (src_sp & 0xFF) == MAV_COMP_ID_ONBOARD_COMPUTER
    if mine.any():
        sp, t_sp = sp[mine], t_sp[mine]
    ap = src_pos == AUTOPILOT_SRC
    t_pos, boot = t_pos[ap], pos["time_boot_ms"][ap].astype(float) * 1e-3
    newest = np.maximum.accumulate(boot) if len(boot) else boot
    idx = np.searchsorted(t_pos, t_sp, side="right") - 1
    keep = idx >= 0  # a setpoint before any state has no vehicle time
    t_v = newest[idx[keep]] if len(newest) else np.zeros(0)
    roll = np.empty(int(keep.sum()))
    pitch = np.empty_like(roll)
    for k, q in enumerate(sp["q"][keep].astype(float)):
        r_n, p_n, y_n = frames.euler_from_quat(q)
        roll[k], pitch[k], _ = frames.euler_ned_to_enu(r_n, p_n, y_n)
    return {"t_s": t_v, "roll": roll, "pitch": pitch, "thrust": sp["thrust"][keep].astype(float),
            "t_pos_s": np.unique(boot)}


def state_delivery(t_pos_s, ts_s: float) -> float | None:
    """Distinct position samples received per SITL period over the span they cover."""
    t = np.asarray(t_pos_s, float)
    if len(t) < 2:
        return None
    return float(len(t) / (round((t[-1] - t[0]) / ts_s) + 1))


def phase_entries(tlog) -> dict:
    """How often the service entered each RM_FS phase (first logged value counts as entered)."""
    from roam_mav.analyze.extract import extract

    s, _ = extract(tlog)
    fs = s.nvf[tm.FAILSAFE]
    fs = fs[np.argsort(fs[:, 0], kind="stable")] if len(fs) else fs
    names = {v: k for k, v in tm.FAILSAFE_CODES.items()}
    out = {k: 0 for k in tm.FAILSAFE_CODES}
    prev = None
    for v in fs[:, 3] if len(fs) else ():
        if v != prev:
            out[names.get(int(v), f"code_{v:g}")] = out.get(names.get(int(v), f"code_{v:g}"), 0) + 1
            prev = v
    return out


# ------------------------------------------------------------------------------------------
# one flight
def fly_one(controller: str, fault: str, duration_s: float, out_dir: Path, seed: int,
            lim: Limits, links_selectable: bool, service_config: str | None = None,
            engage_timeout_s: float = 120.0, lockstep: bool = True) -> dict:
    """One flight of the demo under ``fault``; never raises for a failed flight."""
    from roam_mav.analyze.core import analyze_tlog
    from roam_mav.harness.demo import Flight

    t_wall0 = time.monotonic()
    extra = sitl_args(fault, links_selectable)
    row: dict = {"status": "ok", "reason": None, "fault": fault, "controller": controller,
                 "sitl_args": extra}
    run_dir = Path(out_dir) / fault
    sim_flown = fly_wall = None
    stage = "start"
    with Flight(controller, run_dir, seed, service_config=service_config, extra_sitl=extra,
                lockstep=lockstep) as f:
        try:
            f.start()
            stage = "takeoff"
            f.takeoff()
            stage = "engagement"
            f.wait_engaged(engage_timeout_s)
            stage = "flight"
            t0 = time.monotonic()
            try:
                f.fly(duration_s)
            finally:
                fly_wall = time.monotonic() - t0
                sim_flown = f.gcs.sim_t - f.t_engage_sim
        except Exception as e:  # noqa: BLE001 - a failed flight is a row, not a crash
            row["status"] = "failed"
            row["reason"] = f"{stage}: {e}"
        row["engaged_at_sim_s"] = f.t_engage_sim
        rc = f.stop_service()
        if rc not in (0, None) and row["status"] == "ok":
            row["status"] = "failed"
            row["reason"] = f"service exited with {rc}"
        row["service_rc"] = rc
        row["service_log"] = str(f.run_dir / "service.log")
        row["sitl_log"] = str(f.run_dir / "sitl.log")
        try:
            tlog = f.tlog()
        except RuntimeError as e:
            tlog = None
            row["status"] = "failed"
            row["reason"] = row["reason"] or str(e)
    row.update({"sim_flown_s": sim_flown, "flight_wall_s": fly_wall,
                "lockstep_speedup": (sim_flown / fly_wall if sim_flown and fly_wall else None)})
    nones = dict.fromkeys(("npe_avg_m", "npe_max_m", "npe_terminal_m", "engaged_s",
                           "max_saturation_run_s", "state_delivery"))
    row.update(nones)
    if tlog is not None:
        row["tlog"] = str(tlog)
        try:
            fa = analyze_tlog(tlog, keep_series=False)
            summ_p = tlog.parent / f"{tlog.stem}.summary.json"
            summ = json.loads(summ_p.read_text()) if summ_p.exists() else {}
            counters = summ.get("counters", {})
            sps = setpoints_from_tlog(tlog)
            sat = saturation(sps["t_s"], sps["roll"], sps["pitch"], sps["thrust"], lim)
            row.update({
                "npe_avg_m": fa.npe_avg_m,
                "npe_max_m": (fa.npe_summary_m or {}).get("max"),
                "npe_terminal_m": fa.npe_terminal_m,
                "engaged_s": fa.engaged_s,
                "engaged_samples": fa.engaged_samples,
                "stale_events": counters.get("stale_events", 0) if summ else None,
                "phases": phase_entries(tlog),
                **sat,
                "state_delivery": state_delivery(sps["t_pos_s"], lim.ts_s),
                "setpoint_rate_hz": fa.setpoint_rate_hz,
                "setpoint_max_gap_ms": fa.setpoint_max_gap_ms,
                "service_counters": counters,
                "service_state_counters": summ.get("state", {}),
                "service_summary": str(summ_p) if summ else None,
            })
            if fa.npe_avg_m is None and row["status"] == "ok":
                row["status"] = "failed"
                row["reason"] = f"no NPE: {fa.unavailable.get('npe')}"
        except Exception as e:  # noqa: BLE001 - a damaged flight is a row, not a crash
            row["status"] = "failed"
            row["reason"] = (row["reason"] + "; " if row["reason"] else "") + f"analysis: {e!r}"
    row["wall_s"] = time.monotonic() - t_wall0
    return row


# ------------------------------------------------------------------------------------------
def checks(faults_doc: dict) -> dict:
    """The issue's must-hold figures, per fault (None where it does not apply or is unknown)."""
    out = {}
    for fault, rows in faults_doc.items():
        roam, base = rows.get("roam"), rows.get("baseline")
        c: dict = {"roam_ratio_max": RATIO_MAX.get(fault), "roam_ratio_ok": None,
                   "roam_at_or_below_baseline": None, "roam_saturation_ok": None}
        if roam is not None:
            r = roam.get("ratio_to_clean")
            if fault in RATIO_MAX and r is not None:
                c["roam_ratio_ok"] = bool(r <= RATIO_MAX[fault])
            if roam.get("max_saturation_run_s") is not None:
                c["roam_saturation_ok"] = bool(roam["max_saturation_run_s"] <= SATURATION_RUN_MAX_S)
            if base is not None and roam.get("npe_avg_m") is not None and base.get("npe_avg_m") is not None:
                c["roam_at_or_below_baseline"] = bool(roam["npe_avg_m"] <= base["npe_avg_m"])
            if roam.get("status") != "ok":  # a flight that did not fly through meets nothing
                c["roam_flight_failed"] = roam.get("reason")
                for k in ("roam_ratio_ok", "roam_at_or_below_baseline", "roam_saturation_ok"):
                    if k != "roam_ratio_ok" or fault in RATIO_MAX:
                        c[k] = False
        out[fault] = c
    return out


def run_suite(faults: list[str], controllers: list[str], duration_s: float, seed: int,
              out_dir: Path, service_config: str | None = None, say=print,
              engage_timeout_s: float = 120.0, lockstep: bool = True) -> dict:
    lim = limits_from_config(service_config)
    links_sel = sitl_supports_link_selection()
    if not links_sel:
        say("roam-mav bench --suite faults: WARNING: this SITL has no faults.link.links; the "
            "faults act on every link, the ground station's too")
    doc: dict = {"suite": "faults", "duration_s": duration_s, "seed": seed, "run_dir": str(out_dir),
                 "engage_timeout_s": engage_timeout_s, "lockstep": lockstep,
                 "fault_links": [COMPANION_LINK] if links_sel else "all",
                 "fault_settings": {k: FAULTS[k][0] for k in faults},
                 "limits": lim.to_dict(), "saturation_run_max_s": SATURATION_RUN_MAX_S,
                 "faults": {}}
    t0 = time.monotonic()
    for fault in faults:
        doc["faults"][fault] = {}
        for ctrl in controllers:
            r = fly_one(ctrl, fault, duration_s, Path(out_dir) / ctrl, seed, lim, links_sel,
                        service_config, engage_timeout_s, lockstep)
            if r["status"] != "ok" and _port_race(r["reason"]):
                # demo.free_udp_port closes the port before the service binds it: another
                # process on the machine took it. Not a figure of the flight: fly again, once.
                say(f"  {fault:<12} {ctrl:<9} port taken before the service bound it; again")
                again = fly_one(ctrl, fault, duration_s, Path(out_dir) / f"{ctrl}-again", seed, lim,
                                links_sel, service_config, engage_timeout_s, lockstep)
                again["retried_after"] = r["reason"]
                r = again
            doc["faults"][fault][ctrl] = r
            clean = doc["faults"]["clean"].get(ctrl, {}).get("npe_avg_m")
            r["ratio_to_clean"] = (r["npe_avg_m"] / clean if r["npe_avg_m"] is not None and clean
                                   else None)
            say(f"  {fault:<12} {ctrl:<9} " + (
                f"NPE avg {_f(r['npe_avg_m'], 4)} m, engaged {_f(r['engaged_s'], 1)} s, "
                f"stale {r.get('stale_events')}, saturation {_f(r['max_saturation_run_s'], 2)} s, "
                f"{r['wall_s']:.0f} s wall") + ("" if r["status"] == "ok" else f"  FAILED: {r['reason']}"))
    doc["checks"] = checks(doc["faults"])
    doc["wall_s"] = time.monotonic() - t0
    return doc


def _port_race(reason: str | None) -> bool:
    return bool(reason) and reason.startswith("start:") and "Address already in use" in reason


def _f(v, nd: int) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


def short_reason(reason: str | None, n: int = 90) -> str:
    """A failure reason for the table: its first line, without the list of recent STATUSTEXTs
    (the JSON keeps the whole reason)."""
    lines = [ln.strip() for ln in (reason or "").strip().splitlines() if ln.strip()]
    text = lines[0].split(": [", 1)[0] if lines else ""
    if text.endswith(":") and len(lines) > 1:  # e.g. "service exited:" + a traceback
        text += " " + lines[-1]
    return text if len(text) <= n else text[:n - 3] + "..."


def table(doc: dict) -> str:
    """One row per fault, ROAM and baseline side by side."""
    ctrls = [c for c in CONTROLLERS if any(c in rows for rows in doc["faults"].values())]
    head = ["fault"]
    for c in ctrls:
        head += [f"{c} avg (m)", "max (m)", "x clean", "engaged (s)", "stale", "sat (s)"]
    if len(ctrls) == 2:
        head += ["roam/base"]
    head += ["notes"]
    rows = [head]
    for fault, rs in doc["faults"].items():
        row = [fault]
        notes = []
        for c in ctrls:
            r = rs.get(c)
            if r is None:
                row += ["-"] * 6
                continue
            mark = "" if r["status"] == "ok" else "*"
            row += [_f(r["npe_avg_m"], 4) + mark, _f(r["npe_max_m"], 3), _f(r["ratio_to_clean"], 2),
                    _f(r["engaged_s"], 1), "-" if r.get("stale_events") is None else str(r["stale_events"]),
                    _f(r["max_saturation_run_s"], 2)]
            ph = r.get("phases") or {}
            odd = [f"{k} {v}x" for k, v in ph.items()
                   if v and (k in ("stale_state", "pilot_override") or (k == "engaged" and v > 1))]
            if odd:
                notes.append(f"{c} phases: {', '.join(odd)}")
            if r["status"] != "ok":
                notes.append(f"{c} FAILED: {short_reason(r['reason'])}")
        if len(ctrls) == 2:
            a, b = rs.get("roam", {}).get("npe_avg_m"), rs.get("baseline", {}).get("npe_avg_m")
            row.append(_f(a / b, 2) if a is not None and b else "-")
        ck = doc.get("checks", {}).get(fault, {})
        fails = []
        if ck.get("roam_ratio_ok") is False and not ck.get("roam_flight_failed"):
            fails.append(f"roam x clean > {ck['roam_ratio_max']:g}")
        if ck.get("roam_at_or_below_baseline") is False and not ck.get("roam_flight_failed"):
            fails.append("roam > baseline")
        if ck.get("roam_saturation_ok") is False and not ck.get("roam_flight_failed"):
            fails.append(f"roam at a limit > {SATURATION_RUN_MAX_S:g} s")
        row.append("; ".join(fails + notes) or "ok")
        rows.append(row)
    w = [max(len(r[i]) for r in rows) for i in range(len(head))]
    lines = ["  ".join(c.ljust(w[i]) if i in (0, len(head) - 1) else c.rjust(w[i])
                       for i, c in enumerate(r)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * x for x in w))
    lim = doc["limits"]
    lines.append("")
    tilt_deg = math.degrees(lim["tilt_max_rad"])
    lines.append(f"NPE after engagement (roam_mav.analyze); x clean: over the same controller's clean "
                 f"flight; sat: longest run of sent setpoints at the tilt ({tilt_deg:g} deg, "
                 f"roll/pitch {lim['roll_rad']} rad +- {lim['tol_rad']:g}) or thrust limit "
                 f"({lim['thrust'][0]:.4f}..{lim['thrust'][1]:.4f} +- {lim['tol_thrust']:g}), vehicle "
                 f"time; * failed flight; faults on link(s) {doc['fault_links']}")
    return "\n".join(lines)


def add_arguments(ap: argparse.ArgumentParser) -> None:
    """The ``--suite faults`` options on ``roam-mav bench``'s parser."""
    g = ap.add_argument_group("--suite faults (the demo's flight under link faults)")
    g.add_argument("--realtime", action="store_true", help="fly the SITL in real time, not in "
                   "lockstep (link delays are then wall time, as on a real link)")
    g.add_argument("--faults", default=None, help=f"comma-separated, of {', '.join(FAULTS)} "
                   "(default all; clean is always flown)")
    g.add_argument("--controllers", default=None, help="comma-separated, of roam, baseline (default both)")
    g.add_argument("--seed", type=int, default=None, help="SITL seed, the same for every flight (0)")
    g.add_argument("--out", default=None, help="run directory (default out/faultbench/<UTC time>)")
    g.add_argument("--engage-timeout", type=float, default=None, help="wall seconds to wait for "
                   "the service to engage before the flight is a failure (120)")
    g.add_argument("--service-config", default=None,
                   help="service config: a file or a preset name (default: the service_demo preset)")


SUITE_ONLY = ("faults", "controllers", "seed", "out", "service_config", "engage_timeout")


def dispatch(a: argparse.Namespace, ap: argparse.ArgumentParser) -> int | None:
    """Run the fault suite if ``--suite faults`` (its exit status); None for the controller
    benchmark, after refusing the fault suite's options there."""
    if a.suite != "faults":
        given = [n for n in SUITE_ONLY if getattr(a, n) is not None]
        if given:
            ap.error(", ".join("--" + n.replace("_", "-") for n in given) + " need --suite faults")
        return None
    return main_from_args(a, ap)


def main_from_args(a: argparse.Namespace, ap: argparse.ArgumentParser) -> int:
    """``roam-mav bench --suite faults``, from the bench's parsed arguments."""
    a.seed = 0 if a.seed is None else a.seed
    engage_timeout = 120.0 if a.engage_timeout is None else a.engage_timeout
    if not (engage_timeout > 0 and math.isfinite(engage_timeout)):
        ap.error(f"--engage-timeout must be > 0, got {engage_timeout}")
    try:
        faults = parse_faults(a.faults)
        controllers = parse_controllers(a.controllers)
    except ValueError as e:
        ap.error(str(e))
    duration = a.duration
    if not (duration > 0 and math.isfinite(duration)):
        ap.error(f"--duration must be > 0, got {duration}")
    out = run_dir("faultbench", a.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"roam-mav bench --suite faults: {', '.join(faults)} x {', '.join(controllers)}, "
          f"{duration:g} s of flight each, seed {a.seed}; run dir {out}", flush=True)
    doc = run_suite(faults, controllers, duration, a.seed, out, a.service_config,
                    say=lambda s: print(s, flush=True), engage_timeout_s=engage_timeout,
                    lockstep=not a.realtime)
    print()
    print(table(doc))
    print(f"suite wall time {doc['wall_s']:.0f} s")
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(doc, indent=2, allow_nan=False, default=_json_default))
        print(f"json: {a.json}")
    return 0


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(type(o))


if __name__ == "__main__":  # pragma: no cover
    ap = argparse.ArgumentParser(prog="roam-mav bench --suite faults")
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--json")
    add_arguments(ap)
    args = ap.parse_args()
    sys.exit(main_from_args(args, ap))
