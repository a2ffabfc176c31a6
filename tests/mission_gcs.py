"""The ground station's side of the mission protocol with pymavlink alone (what QGroundControl's
PlanManager and MAVProxy's `wp load` do): upload a list of MISSION_ITEM_INTs to the autopilot
(component 1) and download it back, each step's reply awaited with the protocol's timeout and
retries. For the tests and tests/mission_flights.py; ``c`` is a :class:`roam_mav.harness.sitlproc.Client`."""

from __future__ import annotations

import math
import time

# the MAVLink 2 module itself, whoever imported pymavlink.mavutil first (MAVLINK20)
from pymavlink.dialects.v20 import common as ML

from sitl.config import AutopilotConfig

_HOME = AutopilotConfig()
ORIGIN = (_HOME.home_lat_deg, _HOME.home_lon_deg, _HOME.home_alt_m)  # the SITL's origin and home

GLOBAL = (ML.MAV_FRAME_GLOBAL, ML.MAV_FRAME_GLOBAL_INT, ML.MAV_FRAME_GLOBAL_RELATIVE_ALT,
          ML.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)


def waypoint_items(points, frame=ML.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, hold_s=0.0, radius_m=0.5,
                   yaw_deg=math.nan, command=ML.MAV_CMD_NAV_WAYPOINT, target=(1, 1)) -> list:
    """MISSION_ITEM_INTs of NAV_WAYPOINTs through ``points``: (lat deg, lon deg, alt m) in a
    global frame, (north, east, down) m in a local one."""
    out = []
    for k, (a, b, c) in enumerate(points):
        x, y = ((int(round(a * 1e7)), int(round(b * 1e7))) if frame in GLOBAL
                else (int(round(a * 1e4)), int(round(b * 1e4))))
        out.append(ML.MAVLink_mission_item_int_message(*target, k, frame, command, int(k == 0), 1,
                                                       hold_s, radius_m, 0.0, yaw_deg, x, y, float(c), 0))
    return out


def upload(c, items, target=(1, 1), timeout_s: float = 1.5, retries: int = 5) -> int:
    """MISSION_COUNT, then each MISSION_ITEM_INT the autopilot asks for; the MISSION_ACK's type
    (MAV_MISSION_ACCEPTED = 0), or TimeoutError."""
    c.last.pop("MISSION_ACK", None)
    asked = []
    c.handlers["MISSION_REQUEST_INT"] = c.handlers["MISSION_REQUEST"] = asked.append
    try:
        for _ in range(retries + 1):
            c.mav.mission_count_send(*target, len(items), 0)
            t_end = time.monotonic() + timeout_s
            while time.monotonic() < t_end:
                c.pump(0.02)
                while asked:
                    m = asked.pop(0)
                    if 0 <= m.seq < len(items):
                        it = items[m.seq]
                        it.seq = m.seq
                        c.mav.send(it)
                        t_end = time.monotonic() + timeout_s
                ack = c.last.get("MISSION_ACK")
                if ack is not None and ack.mission_type == 0:
                    return ack.type
            if c.counts["MISSION_REQUEST_INT"] + c.counts["MISSION_REQUEST"]:
                break  # it answered, then went silent: not a lost COUNT
        raise TimeoutError("mission upload: no MISSION_ACK")
    finally:
        c.handlers.pop("MISSION_REQUEST_INT", None)
        c.handlers.pop("MISSION_REQUEST", None)


def download(c, target=(1, 1), timeout_s: float = 1.5) -> list:
    """MISSION_REQUEST_LIST, then MISSION_REQUEST_INT per seq; the items (a MISSION_ACK sent)."""
    c.last.pop("MISSION_COUNT", None)
    c.mav.mission_request_list_send(*target, 0)
    count = c.wait(lambda: c.last.get("MISSION_COUNT"), timeout_s, "MISSION_COUNT").count
    out = []
    for seq in range(count):
        c.last.pop("MISSION_ITEM_INT", None)
        c.mav.mission_request_int_send(*target, seq, 0)
        out.append(c.wait(lambda s=seq: (m := c.last.get("MISSION_ITEM_INT")) is not None
                          and m.seq == s and m, timeout_s, f"item {seq}"))
    c.mav.mission_ack_send(*target, ML.MAV_MISSION_ACCEPTED, 0)
    return out
