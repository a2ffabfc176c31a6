"""The autopilot's mission flown end to end (issue 13, deliverable 3): roam-sitl (lockstep) and
roam-mav run (``mission.kind = "autopilot"``) as processes over loopback UDP, this process the
ground station (roam_mav.harness.demo.Flight) that uploads a 5-waypoint mission to the SITL with
pymavlink's mission protocol (tests/mission_gcs.py), arms and takes off; the service reads the
mission from the autopilot, engages OFFBOARD and flies it. The figures of docs/benchmarks.md's
"The autopilot's mission" (what it flies: docs/references.md):

    PYTHONPATH=. python tests/mission_flights.py [--out DIR]

From the GCS: each MISSION_ITEM_REACHED (forwarded by the SITL from the service's component)
with the vehicle time it came at; from the service's tlog: the vehicle time of each reach (the
LOCAL_POSITION_NED before it), the engagement (the first REF_NED), the final distance from the
last waypoint, the longest run of setpoints at the thrust or tilt limit.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

import numpy as np
from mission_gcs import ML, ORIGIN, upload, waypoint_items

from roam_mav import telemetry as tm
from roam_mav.frames import ned_to_global
from roam_mav.harness.demo import Flight
from roam_mav.harness.faultbench import limits_from_config, saturation, setpoints_from_tlog

# NED (m) of the five waypoints, relative altitude = -down; item 2 holds 1 s, item 3 turns to 90 deg
MISSION_NED = [(3.0, 0.0, -3.0), (3.0, 3.0, -3.0), (0.0, 3.0, -4.0), (0.0, 0.0, -3.0), (1.5, 1.5, -2.5)]
HOLD_S = [0.0, 0.0, 1.0, 0.0, 0.0]
YAW_DEG = [math.nan, math.nan, math.nan, 90.0, math.nan]
RADIUS_M = 0.3


def mission_items(frame=ML.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, home: bool = False) -> list:
    """The five waypoints; ``home``: after a home item at seq 0, as ground stations upload to
    ArduPilot (seqs 1..5 then)."""
    items = waypoint_items([ORIGIN], frame=ML.MAV_FRAME_GLOBAL_INT) if home else []
    for k0, (n, e, d) in enumerate(MISSION_NED):
        k = len(items)  # the seq
        lat, lon, alt = ned_to_global(n, e, d, ORIGIN)
        items += waypoint_items([(lat, lon, alt - ORIGIN[2])], frame=frame, hold_s=HOLD_S[k0],
                                radius_m=RADIUS_M, yaw_deg=YAW_DEG[k0])
        items[-1].seq = k
        items[-1].current = int(k == 0)
    return items


def service_config(out: Path, extra: str = "") -> Path:
    cfg = Path(out) / "service_mission.toml"
    cfg.write_text('base = "service_demo"\n\n[mission]\nkind = "autopilot"\n\n'
                   '[mission.autopilot]\nreload_s = 1.0\n' + extra)
    return cfg


def tlog_events(tlog) -> dict:
    """From the service's tlog: (seq, vehicle time) of each MISSION_ITEM_REACHED it sent, the
    first REF_NED's time, the positions (t, n, e, d), the service's STATUSTEXTs."""
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(str(tlog))
    t_s = None
    reached, pos, texts = [], [], []
    t_engage = None
    while (msg := m.recv_match(type=["LOCAL_POSITION_NED", "MISSION_ITEM_REACHED", "DEBUG_VECT",
                                     "STATUSTEXT"])) is not None:
        mt = msg.get_type()
        if mt == "LOCAL_POSITION_NED":
            t_s = msg.time_boot_ms / 1000.0
            pos.append((t_s, msg.x, msg.y, msg.z))
        elif mt == "MISSION_ITEM_REACHED":
            reached.append((msg.seq, t_s))
        elif mt == "DEBUG_VECT" and msg.name == tm.REF_NED and t_engage is None:
            t_engage = msg.time_usec / 1e6
        elif mt == "STATUSTEXT" and msg.get_srcComponent() == 191:
            texts.append(msg.text)
    return {"reached": reached, "t_engage_s": t_engage, "pos": np.array(pos).reshape(-1, 4),
            "texts": texts}


def fly_mission(out: Path, hold_after_s: float = 3.0, timeout_s: float = 120.0,
                autopilot: str = "px4") -> dict:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = service_config(out)
    seen = []  # (seq, sim time, source component) of MISSION_ITEM_REACHED at the GCS
    apm = autopilot == "ardupilot"
    last = len(MISSION_NED) - (0 if apm else 1)
    with Flight("roam", out / "flight", service_config=str(cfg), autopilot=autopilot) as f:
        f.start()
        gcs = f.gcs
        gcs.handlers["MISSION_ITEM_REACHED"] = lambda m: seen.append(
            (m.seq, gcs.sim_t, m.get_srcComponent()))
        ack = upload(gcs, mission_items(home=apm))
        if ack != ML.MAV_MISSION_ACCEPTED:
            raise RuntimeError(f"mission upload refused: {ack}")
        f.takeoff()
        f.wait_engaged(60)
        gcs.wait(lambda: any(s == last for s, _t, _c in seen), timeout_s,
                 "the last MISSION_ITEM_REACHED")
        t_last = gcs.sim_t
        gcs.wait(lambda: gcs.sim_t > t_last + hold_after_s, 60, "the hold after the mission")
        final = np.array(gcs.pos)
        still_offboard = gcs.offboard()
        texts_gcs = list(gcs.texts)
        rc = f.stop_service()
        tlog = f.tlog()
    ev = tlog_events(tlog)
    goal = np.array(MISSION_NED[-1])
    t0 = ev["t_engage_s"]
    reach = [(s, t - t0) for s, t in ev["reached"]]
    lim = limits_from_config(cfg)
    sps = setpoints_from_tlog(tlog)
    k = sps["t_s"] >= t0
    sat = saturation(sps["t_s"][k], sps["roll"][k], sps["pitch"][k], sps["thrust"][k], lim)
    return {
        "rc": rc, "tlog": str(tlog), "still_offboard": still_offboard,
        "gcs_reached": [(s, c) for s, _t, c in seen],
        "reached_s": reach,                       # (seq, vehicle s after the engagement)
        "mission_s": reach[-1][1] if reach else None,
        "final_error_m": float(np.linalg.norm(final - goal)),
        "final_error_tlog_m": float(np.linalg.norm(ev["pos"][-1, 1:] - goal)),
        "max_thrust_run_s": sat["max_thrust_run_s"], "max_saturation_run_s": sat["max_saturation_run_s"],
        "texts": ev["texts"], "gcs_texts": texts_gcs,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=None)
    ap.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4",
                    help="the SITL's face (ardupilot: a home item at seq 0, GUIDED_NOGPS)")
    args = ap.parse_args(argv)
    out = Path(args.out or tempfile.mkdtemp(prefix="mission_flights_"))
    r = fly_mission(out, autopilot=args.autopilot)
    print("reached (seq, s after the engagement): "
          + ", ".join(f"{s}: {t:.2f}" for s, t in r["reached_s"]))
    print(f"mission flown in {r['mission_s']:.2f} s; final error {r['final_error_m']:.3f} m "
          f"(GCS), {r['final_error_tlog_m']:.3f} m (tlog); longest thrust-limit run "
          f"{r['max_thrust_run_s']:.2f} s, at a limit {r['max_saturation_run_s']:.2f} s")
    print("service texts: " + " | ".join(r["texts"]))
    print(f"tlog: {r['tlog']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
