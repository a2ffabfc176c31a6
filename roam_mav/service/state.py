"""The vehicle state from MAVLink: LOCAL_POSITION_NED + ATTITUDE, or ODOMETRY.

A control step runs on each *fresh* state. With two messages, the newest LOCAL_POSITION_NED
and ATTITUDE whose ``time_boot_ms`` agree within ``max_skew_s`` (less than half a control
period, so a pair never spans two periods) form one state; each message waits in a small
buffer for its partner, so a lost, duplicated or extra message costs that one period and never
shifts the pairing of the next ones. With ODOMETRY, each new message is a state.

What is never flown (each counted in :attr:`StateInput.counters`):

* a message older than or as old as the last state used (``reordered``: duplicates and
  reordered packets);
* a value that is not finite or outside the physical bounds (``implausible``: position, speed,
  body rates, attitude; ``state.max_*``);
* a state that the last accepted one cannot have become (``gated``, the innovation gate): the
  position further from the last position + velocity * dt than ``gate_accel_m_s2`` dt^2 / 2 +
  ``gate_pos_margin_m``, the velocity further than ``gate_accel_m_s2`` dt +
  ``gate_vel_margin_m_s``, roll or pitch further than ``max_rate_rad_s`` dt + 0.3 rad. After
  ``reseed_s`` without an accepted state the gate has nothing recent to compare with: it then
  needs ``evidence`` states in a row that agree with each other before it accepts one.
* a message on another timeline: ``time_boot_ms`` back by more than ``backwards_tolerance_s``
  (an autopilot reboot?) or ahead by more than ``max_forward_s`` (one forged or corrupted
  frame?). Such messages are held as a candidate timeline; it is adopted only when it has
  given ``evidence`` complete states in a row while the current timeline has been silent.
  Adopting a timeline that went back raises :class:`Reboot`; one that went forward (the
  telemetry came back after a long outage) is counted. A single odd timestamp therefore never
  reads as a reboot and never locks out the real stream.

Staleness (wall time since the last fresh state) is the caller's business:
:attr:`StateInput.last_fresh_wall`. Conversion to the controller's frame: :mod:`roam_mav.frames`
only.
"""

from __future__ import annotations

import math
from collections import Counter, deque

import numpy as np
from pymavlink.dialects.v20 import common as _m

from .. import frames
from .config import StateConfig

MAV_FRAME_LOCAL_NED = _m.MAV_FRAME_LOCAL_NED
MAV_FRAME_BODY_FRD = _m.MAV_FRAME_BODY_FRD
MAV_FRAME_LOCAL_FRD = _m.MAV_FRAME_LOCAL_FRD
BUFFER = 8          # messages of each kind waiting for a partner
ANGLE_MARGIN_RAD = 0.3


class Reboot(Exception):
    """The autopilot's clock went back, consistently: it rebooted."""


class _Timeline:
    """Messages waiting for a partner on one timeline: {t_ms: payload} per kind, newest kept."""

    __slots__ = ("pos", "att", "last_ms", "states")

    def __init__(self):
        self.pos: dict = {}
        self.att: dict = {}
        self.last_ms: float | None = None   # the newest message time seen on it
        self.states = 0                      # complete states formed on it (candidates)

    def put(self, kind: str, t: float, payload) -> None:
        buf = self.pos if kind == "pos" else self.att
        buf[t] = payload
        if len(buf) > BUFFER:
            del buf[min(buf)]
        if self.last_ms is None or t > self.last_ms:
            self.last_ms = t

    def pair(self, kind: str, t: float, skew: float):
        """The partner (t_other, payload) of the message of ``kind`` at t, nearest in time
        within ``skew``, or None."""
        other = self.att if kind == "pos" else self.pos
        best = None
        for to in other:
            d = abs(to - t)
            if d <= skew and (best is None or d < abs(best - t)):
                best = to
        return None if best is None else (best, other[best])

    def drop_through(self, t: float) -> None:
        for buf in (self.pos, self.att):
            for k in [k for k in buf if k <= t]:
                del buf[k]


class StateInput:
    def __init__(self, cfg: StateConfig, ts: float = 0.02):
        self.cfg = cfg
        self.pairs = cfg.source != "odometry"             # LOCAL_POSITION_NED + ATTITUDE
        self.odometry_too = cfg.source in ("odometry", "redundant")
        self.min_gap_ms = 0.5 * ts * 1000.0  # one state a period: a twin within half is a duplicate
        self.counters: Counter = Counter()
        self.skew_ms = cfg.max_skew_s * 1000.0
        self.back_ms = cfg.backwards_tolerance_s * 1000.0
        self.fwd_ms = cfg.max_forward_s * 1000.0
        self.reset()

    def reset(self) -> None:
        self.main = _Timeline()
        self.cand: _Timeline | None = None
        self.cand_back = False
        self.pos = None          # (t_ms, pos_ned, vel_ned) of the last state used
        self.last_used_ms = None
        self.last_fresh_wall = None   # perf_counter of the last fresh state
        self.x = None
        self.t_s = None
        self.times = deque(maxlen=50)  # vehicle times of the last fresh states
        self._ready = None       # (x, t_ms, pos) formed by the last message, for take()
        self.gate_ref = None     # (t_ms, pos_ned, vel_ned, roll, pitch) of the last accepted
        self.seed_run: list = []  # consecutive mutually consistent states while re-seeding

    # -- plausibility ------------------------------------------------------------------------
    def _plausible_pos(self, vals) -> bool:
        c = self.cfg
        if not all(math.isfinite(v) for v in vals):
            return False
        return (max(abs(vals[0]), abs(vals[1]), abs(vals[2])) <= c.max_position_m
                and math.sqrt(vals[3] ** 2 + vals[4] ** 2 + vals[5] ** 2) <= c.max_speed_m_s)

    def _plausible_att(self, roll, pitch, yaw, rates) -> bool:
        if not all(math.isfinite(v) for v in (roll, pitch, yaw, *rates)):
            return False
        lim = math.pi + 1e-3
        return (abs(roll) <= lim and abs(pitch) <= math.pi / 2 + 1e-3 and abs(yaw) <= lim
                and max(abs(r) for r in rates) <= self.cfg.max_rate_rad_s)

    def _consistent(self, ref, t_ms, pos, vel, roll, pitch) -> bool:
        """The innovation gate: could the state ``ref`` have become this one in the time
        between them (see the module docstring)?"""
        c = self.cfg
        dt = max(0.0, (t_ms - ref[0]) / 1000.0)
        p0, v0 = ref[1], ref[2]
        ep = math.sqrt(sum((pos[i] - p0[i] - v0[i] * dt) ** 2 for i in range(3)))
        if ep > 0.5 * c.gate_accel_m_s2 * dt * dt + c.gate_pos_margin_m:
            return False
        ev = math.sqrt(sum((vel[i] - v0[i]) ** 2 for i in range(3)))
        if ev > c.gate_accel_m_s2 * dt + c.gate_vel_margin_m_s:
            return False
        lim = c.max_rate_rad_s * dt + ANGLE_MARGIN_RAD
        return abs(frames.wrap_pi(roll - ref[3])) <= lim and abs(pitch - ref[4]) <= lim

    def _gate(self, t_ms, pos, vel, roll, pitch) -> bool:
        """True if the state may be flown; keeps the gate's reference."""
        new = (t_ms, tuple(pos), tuple(vel), roll, pitch)
        ref = self.gate_ref
        if ref is not None and t_ms - ref[0] <= self.cfg.reseed_s * 1000.0:
            if self._consistent(ref, t_ms, pos, vel, roll, pitch):
                self.gate_ref = new
                return True
            self.counters["gated"] += 1
            return False
        # nothing recent to compare with: several states that agree with each other
        run = self.seed_run
        if run and not self._consistent(run[-1], t_ms, pos, vel, roll, pitch):
            run.clear()
        run.append(new)
        if len(run) < self.cfg.evidence:
            self.counters["gate_seeding"] += 1
            return False
        run.clear()
        self.gate_ref = new
        return True

    # -- timelines ---------------------------------------------------------------------------
    def _route(self, t: float) -> _Timeline | None:
        """The timeline a message at t belongs to, or None to drop it."""
        last = self.last_used_ms
        if last is None:
            return self.main
        if last < t < last + self.min_gap_ms:
            self.counters["twins"] += 1  # the same period again (redundant streams, jitter)
            return None
        if last < t <= last + self.fwd_ms:
            if self.cand is not None:  # the current timeline is alive: the candidate was noise
                self.counters["timeline_outliers"] += 1
                self.cand = None
            return self.main
        if last - self.back_ms <= t <= last:
            self.counters["reordered" if t < last else "twins"] += 1
            return None
        back = t < last
        c = self.cand
        if c is not None and (back != self.cand_back or (c.last_ms is not None and (
                t - c.last_ms > self.fwd_ms or c.last_ms - t > self.back_ms))):
            c = None  # not the candidate's timeline either: start over with this one
        if c is None:
            c = self.cand = _Timeline()
            self.cand_back = back
        self.counters["timeline_candidate"] += 1
        return c

    def _adopt(self, t_ms: float) -> None:
        """The candidate timeline has given enough evidence (its state at ``t_ms``): it
        becomes the current one."""
        c, back = self.cand, self.cand_back
        self.cand = None
        self.main = c
        self.last_used_ms = t_ms
        self.gate_ref = None
        self.seed_run.clear()
        if back:
            self.counters["reboots"] += 1
            raise Reboot(f"time_boot went back to {t_ms:.0f} ms "
                         f"over {self.cfg.evidence} consistent states")
        self.counters["timeline_jumps"] += 1

    # -- messages ----------------------------------------------------------------------------
    def on_local_position(self, m) -> None:
        vals = (m.x, m.y, m.z, m.vx, m.vy, m.vz)
        if not self._plausible_pos(vals):
            self.counters["implausible"] += 1
            return
        self._message("pos", float(m.time_boot_ms), (vals[:3], vals[3:]))

    def on_attitude(self, m) -> None:
        rates = (m.rollspeed, m.pitchspeed, m.yawspeed)
        if not self._plausible_att(m.roll, m.pitch, m.yaw, rates):
            self.counters["implausible"] += 1
            return
        self._message("att", float(m.time_boot_ms), (m.roll, m.pitch, m.yaw, rates))

    def on_odometry(self, m) -> None:
        if m.frame_id not in (MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_FRD):
            self.counters["odometry_frame"] += 1
            return
        q = tuple(m.q)
        pv = (m.x, m.y, m.z, m.vx, m.vy, m.vz)
        rates = (m.rollspeed, m.pitchspeed, m.yawspeed)
        if not (self._plausible_pos(pv) and all(math.isfinite(v) for v in q)
                and abs(math.sqrt(sum(v * v for v in q)) - 1.0) < 0.01):
            self.counters["implausible"] += 1
            return
        body = m.child_frame_id == MAV_FRAME_BODY_FRD
        vel = pv[3:]
        if body:
            vel = tuple(frames.rot_from_quat(q) @ np.asarray(vel, float))
        roll, pitch, yaw = frames.euler_from_quat(q)
        if not self._plausible_att(roll, pitch, yaw, rates):
            self.counters["implausible"] += 1
            return
        t = m.time_usec / 1000.0
        tl = self._route(t)
        if tl is None:
            return
        tl.put("pos", t, (pv[:3], vel))
        tl.put("att", t, (roll, pitch, yaw, rates))
        self._form(tl, "pos", t, (pv[:3], vel), both=True)

    def _message(self, kind: str, t: float, payload) -> None:
        tl = self._route(t)
        if tl is None:
            return
        tl.put(kind, t, payload)
        self._form(tl, kind, t, payload)

    def _form(self, tl: _Timeline, kind: str, t: float, payload, both: bool = False) -> None:
        got = tl.pair(kind, t, 0.0 if both else self.skew_ms)
        if got is None:
            self.counters["waiting"] += 1
            return
        to, other = got
        (tp, pv), (ta, av) = ((t, payload), (to, other)) if kind == "pos" else ((to, other), (t, payload))
        ts = max(tp, ta)
        tl.drop_through(ts)
        if tl is not self.main:
            tl.states += 1
            if tl.states < self.cfg.evidence:
                return
            self._adopt(ts)  # raises Reboot for a timeline that went back
        pos, vel = pv
        roll, pitch, yaw, rates = av
        if not self._gate(ts, pos, vel, roll, pitch):
            return  # its messages are dropped; the timeline stays where it was
        x = frames.state_from_ned(pos, vel, rates, roll, pitch, yaw)
        self._ready = (x, ts, (ts, pos, vel))

    def take(self, now: float) -> tuple[np.ndarray, float] | None:
        """The fresh state (12-state ENU/FLU, autopilot time in s) formed by the last message,
        if any, else None. ``now`` (perf_counter) becomes :attr:`last_fresh_wall`."""
        r = self._ready
        if r is None:
            return None
        self._ready = None
        x, t, pos = r
        self.pos = pos
        self.last_used_ms = t
        self.last_fresh_wall = now
        self.x = x
        self.t_s = t / 1000.0
        self.times.append(self.t_s)
        self.counters["states"] += 1
        return x, self.t_s

    def rate_hz(self) -> float | None:
        """Fresh states per second of vehicle time over the last 50."""
        if len(self.times) < 10 or self.times[-1] <= self.times[0]:
            return None
        return (len(self.times) - 1) / (self.times[-1] - self.times[0])

    def position_ned(self):
        return None if self.pos is None else self.pos[1]
