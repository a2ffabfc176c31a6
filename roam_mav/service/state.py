"""The vehicle state from MAVLink: LOCAL_POSITION_NED + ATTITUDE, or ODOMETRY.

A control step runs on each *fresh* state: with two messages, once both a LOCAL_POSITION_NED
and an ATTITUDE newer than the last state used have arrived and their ``time_boot_ms`` agree
within ``max_skew_s`` (in lockstep they carry the same sim time; on a real PX4 streaming both
at 50 Hz this steps at 50 Hz whatever their order); with ODOMETRY, on each new message.

Checks: the autopilot's time must move forward (a message older than the last one is dropped
as reordered; a jump back by more than ``backwards_tolerance_s`` is an autopilot reboot);
every value must be finite. Staleness (wall time since the last fresh state) is the caller's
business: :attr:`StateInput.last_fresh_wall`. Conversion to the controller's frame:
:mod:`roam_mav.frames` only.
"""

from __future__ import annotations

import math
from collections import Counter, deque

import numpy as np

from .. import frames
from .config import StateConfig

MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_FRD = 12
MAV_FRAME_LOCAL_FRD = 20


class Reboot(Exception):
    """The autopilot's clock went back: it rebooted."""


class StateInput:
    def __init__(self, cfg: StateConfig):
        self.cfg = cfg
        self.odometry = cfg.source == "odometry"
        self.counters: Counter = Counter()
        self.skew_ms = cfg.max_skew_s * 1000.0
        self.back_ms = cfg.backwards_tolerance_s * 1000.0
        self.reset()

    def reset(self) -> None:
        self.pos = None          # (t_ms, pos_ned, vel_ned)
        self.att = None          # (t_ms, roll, pitch, yaw, rates)
        self.pos_new = False
        self.att_new = False
        self.last_pos_ms = None
        self.last_att_ms = None
        self.last_used_ms = None
        self.last_fresh_wall = None   # perf_counter of the last fresh state
        self.x = None
        self.t_s = None
        self.times = deque(maxlen=50)  # vehicle times of the last fresh states

    def _check_time(self, t_ms: float, last: float | None, kind: str) -> bool:
        if last is None or t_ms > last:
            return True
        if last - t_ms > self.back_ms:
            self.counters["reboots"] += 1
            raise Reboot(f"{kind} time_boot went back from {last:.0f} to {t_ms:.0f} ms")
        self.counters["reordered"] += 1
        return False

    def on_local_position(self, m) -> None:
        t = float(m.time_boot_ms)
        if not self._check_time(t, self.last_pos_ms, "LOCAL_POSITION_NED"):
            return
        vals = (m.x, m.y, m.z, m.vx, m.vy, m.vz)
        if not all(math.isfinite(v) for v in vals):
            self.counters["invalid"] += 1
            return
        self.last_pos_ms = t
        self.pos = (t, vals[:3], vals[3:])
        self.pos_new = True

    def on_attitude(self, m) -> None:
        t = float(m.time_boot_ms)
        if not self._check_time(t, self.last_att_ms, "ATTITUDE"):
            return
        vals = (m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed)
        if not all(math.isfinite(v) for v in vals):
            self.counters["invalid"] += 1
            return
        self.last_att_ms = t
        self.att = (t, vals[0], vals[1], vals[2], vals[3:])
        self.att_new = True

    def on_odometry(self, m) -> None:
        t = m.time_usec / 1000.0
        if not self._check_time(t, self.last_pos_ms, "ODOMETRY"):
            return
        if m.frame_id not in (MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_FRD):
            self.counters["odometry_frame"] += 1
            return
        q = tuple(m.q)
        vals = (m.x, m.y, m.z, m.vx, m.vy, m.vz, m.rollspeed, m.pitchspeed, m.yawspeed, *q)
        if not all(math.isfinite(v) for v in vals):
            self.counters["invalid"] += 1
            return
        self.last_pos_ms = t
        self.last_att_ms = t
        x = frames.state_from_odometry_ned((m.x, m.y, m.z), q, (m.vx, m.vy, m.vz),
                                           (m.rollspeed, m.pitchspeed, m.yawspeed),
                                           vel_in_body=(m.child_frame_id == MAV_FRAME_BODY_FRD))
        self.pos = (t, (m.x, m.y, m.z), None)
        self._fresh = (x, t)
        self.pos_new = self.att_new = True

    def take(self, now: float) -> tuple[np.ndarray, float] | None:
        """The fresh state (12-state ENU/FLU, autopilot time in s) if one is complete, else
        None. ``now`` (perf_counter) becomes :attr:`last_fresh_wall`."""
        if not (self.pos_new and self.att_new):
            return None
        if self.odometry:
            x, t = self._fresh
        else:
            tp, pos, vel = self.pos
            ta, roll, pitch, yaw, rates = self.att
            if abs(tp - ta) > self.skew_ms:
                # not one state: wait for the older of the two to be renewed
                self.counters["skewed"] += 1
                if tp < ta:
                    self.pos_new = False
                else:
                    self.att_new = False
                return None
            x = frames.state_from_ned(pos, vel, rates, roll, pitch, yaw)
            t = max(tp, ta)
        self.pos_new = self.att_new = False
        self.last_used_ms = t
        self.last_fresh_wall = now
        self.x = x
        self.t_s = t / 1000.0
        self.times.append(self.t_s)
        self.counters["states"] += 1
        return x, t / 1000.0

    def rate_hz(self) -> float | None:
        """Fresh states per second of vehicle time over the last 50."""
        if len(self.times) < 10 or self.times[-1] <= self.times[0]:
            return None
        return (len(self.times) - 1) / (self.times[-1] - self.times[0])

    def position_ned(self):
        return None if self.pos is None else self.pos[1]
