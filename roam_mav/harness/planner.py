"""``python -m roam_mav.harness.planner``: a planner as its own process, streaming a reference
to the companion service as SET_POSITION_TARGET_LOCAL_NED (what ``roam-mav demo --reference
stream`` runs beside the SITL and the service).

    python -m roam_mav.harness.planner --connect udpin:127.0.0.1:PORT [--rate 10]
        [--fields pva|p] [--service-config service_demo] [--path figure8] [--json PATH]

It listens on its own link of the autopilot (the SITL sends its telemetry there and forwards
the targets to the companion's link, as PX4's forwarding does), as system 1, component 195
(MAV_COMP_ID_PATHPLANNER: the companion's own system, one of the default
``reference.sources``), and addresses the service (1/191) only, never a broadcast. Its clock is
the vehicle's (LOCAL_POSITION_NED time_boot_ms), so that it streams at ``--rate`` Hz of vehicle
time in lockstep as in real time. It waits until the vehicle is above ``--wait-altitude`` and
slower than ``--wait-speed``, anchors the path there (the same path and anchoring as the
service's ``mission.kind``: :func:`roam_mav.service.mission.make_mission`, ``anchored``) and
streams position, velocity and acceleration (``--fields pva``) or position only (``p``) with
the yaw, until SIGTERM; ``--json`` then gets the last target sent (NED) and the count.

``--message trajectory``: instead of one target per tick, TRAJECTORY_REPRESENTATION_WAYPOINTS
(for ``reference.input = "trajectory"``): ``--chunks`` messages of 5 points each, spaced
``--dt`` s (the service's ``reference.trajectory_dt_s``), the first point at the tick's vehicle
time (time_usec, since boot) and each message after the previous one's points (the service
splices each at its start: 2 x 5 points at 0.2 s look 1.8 s ahead, more than the MPC's
horizon). ``--json``'s last target is then the last point sent.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import signal
import sys
import time

import numpy as np
from pymavlink import mavutil

from roam_mav.frames import enu_rows_to_ned, enu_to_ned, euler_enu_to_ned, ned_to_enu
from roam_mav.service.config import load_service_config
from roam_mav.service.mission import anchored, make_mission

ML = mavutil.mavlink
PATHPLANNER = 195


def send_trajectory(conn, path, t_vehicle: float, t_path: float, dt: float, fields: str):
    """One TRAJECTORY_REPRESENTATION_WAYPOINTS: 5 points of ``path`` from its time ``t_path``
    (vehicle time ``t_vehicle``, the message's time_usec), ``dt`` apart; NED rows sent."""
    p, v, a, yaw = path.eval(t_path + dt * np.arange(5))
    pn, vn, an = (enu_rows_to_ned(rows) for rows in (p, v, a))
    if fields == "p":
        vn[:] = an[:] = np.nan
    yn = [euler_enu_to_ned(0.0, 0.0, float(y))[2] for y in yaw]
    nan5 = [float("nan")] * 5
    conn.mav.trajectory_representation_waypoints_send(
        int(round(t_vehicle * 1e6)), 5, *(list(map(float, col)) for col in (*pn.T, *vn.T, *an.T)),
        yn, nan5, [ML.MAV_CMD_NAV_WAYPOINT] * 5)
    return pn


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m roam_mav.harness.planner",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--connect", required=True, help="udpin:HOST:PORT (the autopilot sends here)")
    ap.add_argument("--rate", type=float, default=10.0, help="targets per second of vehicle time")
    ap.add_argument("--fields", choices=("pva", "p"), default="pva")
    ap.add_argument("--service-config", default="service_demo")
    ap.add_argument("--path", default="figure8", choices=("figure8", "paper", "hover"))
    ap.add_argument("--target", default="1/191", help="SYS/COMP of the service")
    ap.add_argument("--system", type=int, default=1)
    ap.add_argument("--component", type=int, default=PATHPLANNER)
    ap.add_argument("--wait-altitude", type=float, default=2.0)
    ap.add_argument("--wait-speed", type=float, default=0.4)
    ap.add_argument("--json", default=None)
    ap.add_argument("--message", choices=("target", "trajectory"), default="target",
                    help="SET_POSITION_TARGET_LOCAL_NED or TRAJECTORY_REPRESENTATION_WAYPOINTS")
    ap.add_argument("--dt", type=float, default=0.2, help="trajectory: point spacing (s)")
    ap.add_argument("--chunks", type=int, default=2, help="trajectory: messages per tick")
    args = ap.parse_args(argv)
    if not args.rate > 0 or not args.dt > 0 or args.chunks < 1:
        print("planner: --rate and --dt must be > 0, --chunks >= 1", file=sys.stderr)
        return 2
    scfg = load_service_config(args.service_config)
    scfg = dataclasses.replace(scfg, mission=dataclasses.replace(scfg.mission, kind=args.path))
    path = make_mission(scfg, scfg.controller_config())
    tsys, tcomp = (int(v) for v in args.target.split("/"))
    conn = mavutil.mavlink_connection(args.connect, source_system=args.system,
                                      source_component=args.component)
    stop = []
    signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
    mask = 2048 | (0 if args.fields == "pva" else (8 | 16 | 32 | 64 | 128 | 256))
    state = {"anchored": None, "t0": None, "next": None, "sent": 0, "last": None, "t_last": None}
    quiet = False
    next_hb = 0.0
    while not stop:
        m = conn.recv_match(blocking=True, timeout=0.05)
        now = time.monotonic()
        if m is not None and now >= next_hb:  # (udpin: it can send once it has heard the link)
            next_hb = now + 1.0
            conn.mav.heartbeat_send(ML.MAV_TYPE_ONBOARD_CONTROLLER, ML.MAV_AUTOPILOT_INVALID, 0, 0,
                                    ML.MAV_STATE_ACTIVE)
        if m is None or m.get_type() != "LOCAL_POSITION_NED":
            continue
        if (m.get_srcSystem(), m.get_srcComponent()) != (1, 1):
            continue
        if not quiet:  # the telemetry this link needs: the clock and the position only
            quiet = True
            for mid, hz in ((ML.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20), (ML.MAVLINK_MSG_ID_ATTITUDE, 0),
                            (ML.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 0), (ML.MAVLINK_MSG_ID_DEBUG_VECT, 0),
                            (ML.MAVLINK_MSG_ID_ODOMETRY, 0), (ML.MAVLINK_MSG_ID_HIGHRES_IMU, 0)):
                conn.mav.command_long_send(1, 1, ML.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mid,
                                           (1e6 / hz) if hz else -1, 0, 0, 0, 0, 0)
        t = m.time_boot_ms / 1000.0
        if state["anchored"] is None:
            speed = float(np.linalg.norm([m.vx, m.vy, m.vz]))
            if -m.z >= args.wait_altitude and speed <= args.wait_speed:
                state["anchored"] = anchored(path, ned_to_enu([m.x, m.y, m.z]))
                state["anchor_ned"] = [float(m.x), float(m.y), float(m.z)]
                state["t0"] = t
                state["next"] = t
                print(f"planner: anchored at N{m.x:.2f} E{m.y:.2f} D{m.z:.2f}, t = {t:.2f} s; "
                      f"streaming {args.fields} at {args.rate:g} Hz to {tsys}/{tcomp}", flush=True)
            continue
        if t + 1e-6 < state["next"]:
            continue
        state["next"] += 1.0 / args.rate
        if state["next"] < t:  # fell behind (a gap): on from now
            state["next"] = t + 1.0 / args.rate
        if args.message == "trajectory":
            for c in range(args.chunks):
                t_c = t + c * 5 * args.dt
                pts = send_trajectory(conn, state["anchored"], t_c, t_c - state["t0"], args.dt,
                                      args.fields)
                state["sent"] += 1
                state["last"] = [float(v) for v in pts[-1]]
                state["t_last"] = t_c + 4 * args.dt
            continue
        p, v, a, yaw = state["anchored"].eval(np.array([t - state["t0"]]))
        pn, vn, an = enu_to_ned(p[0]), enu_to_ned(v[0]), enu_to_ned(a[0])
        yaw_ned = euler_enu_to_ned(0.0, 0.0, float(yaw[0]))[2]
        conn.mav.set_position_target_local_ned_send(int(t * 1000), tsys, tcomp,
                                                    ML.MAV_FRAME_LOCAL_NED, mask, *pn, *vn, *an,
                                                    yaw_ned, 0.0)
        state["sent"] += 1
        state["last"] = [float(c) for c in pn]
        state["t_last"] = t
    print(f"planner: stopped after {state['sent']} targets; last N E D {state['last']} at "
          f"t = {state['t_last']}", flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"sent": state["sent"], "last_target_ned": state["last"],
                       "t_last_s": state["t_last"], "t_start_s": state["t0"],
                       "anchor_ned": state.get("anchor_ned")}, fh)
    conn.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
