"""``roam-mav demo --reference stream``: the reference streamed at run time by a separate
planner process (:mod:`roam_mav.harness.planner`) as SET_POSITION_TARGET_LOCAL_NED, against
the same figure-eight flown from the service's config.

Flights (each the demo's: roam-sitl --lockstep and roam-mav run as processes over loopback UDP,
this process the ground station; the planner a third process on a third SITL link, which the
SITL forwards to the companion's as PX4 does):

* ``roam stream 10 Hz pva`` and ``baseline stream 10 Hz pva``: position, velocity and
  acceleration at 10 Hz of vehicle time (``reference.input = "stream"``);
* ``roam config``: the same figure-eight as ``mission.kind = "figure8"``;
* ``roam stream 2 Hz p``: position only at 2 Hz;
* ``roam trajectory 10 Hz``: the same figure as TRAJECTORY_REPRESENTATION_WAYPOINTS
  (``reference.input = "trajectory"``): at 10 Hz two messages of 5 points 0.2 s apart
  (position, velocity, acceleration, yaw), 1.8 s ahead, spliced into the service's queue.

After ``--duration`` s engaged the planner is stopped (SIGTERM): the service's
``reference.timeout_s`` later it says so (STATUSTEXT) and holds at the last target (until then
the reference goes on along the last target's feed-forward, so the vehicle passes the last
target by about speed x timeout and comes back: ``stop_excursion_m``); the demo checks the
hold over the last 2 s of the 6 s after the stop. Figures from each tlog alone: the analyzer's NPE
(against the governed reference the service logged, REF_NED) over the ``--duration`` s after
the engagement, the longest run of setpoints at the thrust limit (faultbench's definition),
the distance to the last target while holding. Must hold (issue 13): ROAM's streamed NPE avg
within 1.5x of the config flight's and at or below the baseline's; at 2 Hz no thrust-limit
run over 0.1 s; the hold within 0.5 m with the STATUSTEXT. The trajectory: its NPE avg within
1.5x of the config flight's and at or below the baseline's; after the planner stops the queue
plays out (1.8 s), stops smoothly and holds its last point (within 0.5 m, "trajectory ended").
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from roam_mav.harness.demo import Flight, Proc, free_udp_port

FLIGHTS = (  # (name, controller, input, rate Hz, fields)
    ("roam stream 10 Hz pva", "roam", "stream", 10.0, "pva"),
    ("baseline stream 10 Hz pva", "baseline", "stream", 10.0, "pva"),
    ("roam config", "roam", "mission", None, None),
    ("roam stream 2 Hz p", "roam", "stream", 2.0, "p"),
    ("roam trajectory 10 Hz", "roam", "trajectory", 10.0, "pva"),
)
HOLD_S = {"stream": 6.0, "trajectory": 9.0}  # the trajectory: 1.8 s queued, then its stop


def _service_config(run_dir: Path, source: str) -> Path:
    cfg = run_dir / f"service_{source}.toml"
    body = 'base = "service_demo"\n\n'
    body += (f'[reference]\ninput = "{source}"\n' if source in ("stream", "trajectory")
             else '[mission]\nkind = "figure8"\n')
    cfg.write_text(body)
    return cfg


def fly_one(name: str, controller: str, source: str, rate: float | None, fields: str | None,
            duration_s: float, out: Path, seed: int = 0, hold_s: float | None = None) -> dict:
    from roam_mav.analyze.core import analyze_tlog
    from roam_mav.harness.faultbench import limits_from_config, saturation, setpoints_from_tlog

    run_dir = out / name.replace(" ", "_")
    run_dir.mkdir(parents=True, exist_ok=True)
    cfg = _service_config(run_dir, source)
    planner = None
    extra_sitl = []
    if source in HOLD_S:
        hold_s = HOLD_S[source] if hold_s is None else hold_s
        port = free_udp_port()
        msg = ["--message", "trajectory"] if source == "trajectory" else []
        planner = Proc([sys.executable, "-m", "roam_mav.harness.planner", "--connect",
                        f"udpin:127.0.0.1:{port}", "--rate", str(rate), "--fields", fields,
                        "--json", str(run_dir / "planner.json"), *msg], run_dir / "planner.log")
        extra_sitl = ["--link", f"udpout:127.0.0.1:{port}"]
    t_wall = time.monotonic()
    row: dict = {"controller": controller, "source": source, "rate_hz": rate, "fields": fields}
    try:
        with Flight(controller, run_dir, seed, service_config=str(cfg), extra_sitl=extra_sitl) as f:
            f.start()
            f.takeoff()
            f.wait_engaged()
            f.fly(duration_s)
            if planner is not None:
                planner.stop()  # SIGTERM: the stream stops
                t_stop = f.gcs.sim_t
                gcs = f.gcs
                track = []
                gcs.handlers["LOCAL_POSITION_NED"] = lambda m: (
                    track.append((m.time_boot_ms / 1000.0, m.x, m.y, m.z)),
                    setattr(gcs, "sim_t", m.time_boot_ms / 1000.0))
                gcs.wait(lambda: gcs.sim_t >= t_stop + hold_s, 60, "the hold")
                pj = json.loads((run_dir / "planner.json").read_text())
                last = np.array(pj["last_target_ned"])
                tr = np.array(track)
                hold = tr[tr[:, 0] >= t_stop + hold_s - 2.0]
                row["planner_targets"] = pj["sent"]
                row["hold_distance_m"] = float(np.linalg.norm(hold[:, 1:] - last, axis=1).max())
                # on the stream's feed-forward until the timeout, then back to the last target
                row["stop_excursion_m"] = float(np.linalg.norm(tr[:, 1:] - last, axis=1).max())
                row["offboard_after_stop"] = gcs.offboard()
            rc = f.stop_service()
            if rc != 0:
                raise RuntimeError(f"service exited with {rc}")
            tlog = f.tlog()
    finally:
        if planner is not None:
            planner.stop()
    if planner is not None:
        pj = json.loads((run_dir / "planner.json").read_text())
        anchor, t_path0 = pj.get("anchor_ned"), pj.get("t_start_s")
    else:
        anchor = t_path0 = None
    row["path_error_avg_m"] = path_error(tlog, duration_s, anchor, t_path0)
    fa = analyze_tlog(tlog, keep_series=True)
    s = fa.series
    npe_t, npe = s.t_npe, s.npe
    win = npe_t <= npe_t[0] + duration_s if len(npe_t) else np.zeros(0, bool)
    lim = limits_from_config(cfg)
    sps = setpoints_from_tlog(tlog)
    sat = saturation(sps["t_s"], sps["roll"], sps["pitch"], sps["thrust"], lim)
    summ = json.loads((tlog.parent / f"{tlog.stem}.summary.json").read_text())
    texts = _statustexts(tlog)
    row.update({
        "npe_avg_m": float(np.mean(npe[win])) if win.any() else None,
        "npe_terminal_m": float(npe[win][-1]) if win.any() else None,
        "npe_avg_whole_flight_m": fa.npe_avg_m,
        "max_thrust_run_s": sat["max_thrust_run_s"],
        "max_saturation_run_s": sat["max_saturation_run_s"],
        "reference_counters": summ.get("reference", {}),
        "stream_lost_text": any("lost" in t or "trajectory ended" in t for t in texts),
        "tlog": str(tlog), "wall_s": time.monotonic() - t_wall,
    })
    return row


def path_error(tlog, duration_s: float, anchor_ned=None, t0_s: float | None = None,
               settle_s: float = 5.0) -> float | None:
    """Mean distance (m) of the vehicle from the figure-eight itself (not the governed
    reference), at the same time, from ``settle_s`` after the engagement to ``duration_s``:
    the planner's path from its anchor and start, or (None) the config's from the engage
    position and time (the first REF_NED). What the preview of the future changes."""
    from pymavlink import mavutil

    from roam_mav import telemetry as tm
    from roam_mav.frames import enu_rows_to_ned, ned_to_enu
    from roam_mav.service.config import load_service_config
    from roam_mav.service.mission import anchored, make_mission

    m = mavutil.mavlink_connection(str(tlog))
    pos, ref0 = [], None
    while (msg := m.recv_match(type=["LOCAL_POSITION_NED", "DEBUG_VECT"])) is not None:
        if msg.get_type() == "LOCAL_POSITION_NED":
            pos.append((msg.time_boot_ms / 1000.0, msg.x, msg.y, msg.z))
        elif msg.name == tm.REF_NED and ref0 is None:
            ref0 = (msg.time_usec / 1e6, msg.x, msg.y, msg.z)
    if ref0 is None or not pos:
        return None
    t_eng = ref0[0]
    if anchor_ned is None:
        anchor_ned, t0_s = ref0[1:], t_eng
    scfg = load_service_config("service_demo")
    scfg = dataclasses.replace(scfg, mission=dataclasses.replace(scfg.mission, kind="figure8"))
    path = anchored(make_mission(scfg, scfg.controller_config()),
                    ned_to_enu(anchor_ned))
    P = np.array(pos)
    P = P[(P[:, 0] >= t_eng + settle_s) & (P[:, 0] <= t_eng + duration_s)]
    if not len(P):
        return None
    want = enu_rows_to_ned(path.eval(P[:, 0] - t0_s)[0])
    return float(np.mean(np.linalg.norm(P[:, 1:] - want, axis=1)))


def _statustexts(tlog) -> list[str]:
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(str(tlog))
    out = []
    while (msg := m.recv_match(type="STATUSTEXT")) is not None:
        if (msg.get_srcSystem(), msg.get_srcComponent()) == (1, 191):
            out.append(msg.text)
    return out


def checks(rows: dict) -> dict:
    r, b, c, slow, traj = (rows.get(n[0]) for n in FLIGHTS)
    out = {}
    if traj and c:
        out["roam_trajectory_within_1.5x_config"] = traj["npe_avg_m"] <= 1.5 * c["npe_avg_m"]
    if traj and b:
        out["roam_trajectory_at_or_below_baseline"] = traj["npe_avg_m"] <= b["npe_avg_m"]
    if r and c:
        out["roam_stream_within_1.5x_config"] = r["npe_avg_m"] <= 1.5 * c["npe_avg_m"]
    if r and b:
        out["roam_stream_at_or_below_baseline"] = r["npe_avg_m"] <= b["npe_avg_m"]
    if slow:
        out["2hz_no_thrust_run_over_0.1s"] = slow["max_thrust_run_s"] <= 0.1
    for n, row in rows.items():
        if row.get("hold_distance_m") is not None:
            out[f"{n}: hold within 0.5 m, said"] = (row["hold_distance_m"] <= 0.5
                                                   and row["stream_lost_text"])
    return out


def table(rows: dict) -> str:
    head = ("flight", "NPE avg (m)", "NPE end (m)", "from the path (m)", "thrust-limit run (s)",
            "saturation run (s)", "stop excursion (m)", "hold dist (m)", "targets")
    lines = [head]
    for n, r in rows.items():
        hd = r.get("hold_distance_m")
        ex = r.get("stop_excursion_m")
        pe = r.get("path_error_avg_m")
        lines.append((n, f"{r['npe_avg_m']:.4f}", f"{r['npe_terminal_m']:.4f}",
                      "-" if pe is None else f"{pe:.4f}", f"{r['max_thrust_run_s']:.2f}",
                      f"{r['max_saturation_run_s']:.2f}",
                      "-" if ex is None else f"{ex:.3f}", "-" if hd is None else f"{hd:.3f}",
                      str(r.get("planner_targets", "-"))))
    w = [max(len(x[i]) for x in lines) for i in range(len(head))]
    txt = ["  ".join(c.rjust(w[i]) if i else c.ljust(w[i]) for i, c in enumerate(x)) for x in lines]
    txt.insert(1, "  ".join("-" * x for x in w))
    return "\n".join(txt)


def run(duration_s: float, out: Path, seed: int = 0, json_path: str | None = None) -> int:
    print(f"roam-mav demo --reference stream: SITL (lockstep) + service + planner over loopback "
          f"UDP, the figure-eight streamed and from config, {duration_s:g} s each; run dir {out}",
          flush=True)
    rows = {}
    for name, ctrl, source, rate, fields in FLIGHTS:
        rows[name] = fly_one(name, ctrl, source, rate, fields, duration_s, out, seed)
        print(f"  {name}: NPE avg {rows[name]['npe_avg_m']:.4f} m ({rows[name]['wall_s']:.0f} s)",
              flush=True)
    ok = checks(rows)
    print()
    print(table(rows))
    print()
    for k, v in ok.items():
        print(f"  {'PASS' if v else 'FAIL'}  {k}")
    for n, r in rows.items():
        print(f"  {n} tlog: {r['tlog']}")
    if json_path:
        Path(json_path).write_text(json.dumps({"duration_s": duration_s, "seed": seed,
                                               "flights": rows, "checks": ok}, indent=2,
                                              default=lambda o: None if isinstance(o, float)
                                              and not math.isfinite(o) else str(o)))
        print(f"  JSON: {json_path}")
    return 0 if all(ok.values()) else 1
