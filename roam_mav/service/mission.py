"""The reference the service flies: the preset's path, hover, figure-eight, a waypoint file, or
the identification manoeuvre's hold (``identify``: the doublets themselves are added to the
setpoint by :mod:`roam_mav.service.manoeuvre`), anchored at the position where control is
engaged (world ENU, like every controller path).

Waypoint file (TOML)::

    frame = "ned"            # or "enu": axes of the points
    speed_m_s = 0.5          # peak speed along each leg
    hold_s = 1.0             # pause at each waypoint (optional)
    points = [[0, 0, 0], [2, 0, -1], [2, 2, -1]]   # m, relative to the engage position

Each leg follows a minimum-jerk profile s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 (zero velocity
and acceleration at both ends), its duration chosen so the peak speed is ``speed_m_s``.
After the last point the reference holds it.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..config import RoamConfig
from ..configio import ConfigError, read_toml
from ..frames import ned_to_enu
from ..paths import HoverPath, OffsetPath, Path, make_path
from .config import ServiceConfig


class WaypointPath(Path):
    """Minimum-jerk legs through (N, 3) ENU points with a fixed yaw."""

    PEAK = 1.875  # peak speed of the minimum-jerk profile / average speed

    def __init__(self, points_enu, speed_m_s: float, hold_s: float = 0.0, yaw: float = 0.0):
        pts = np.asarray(points_enu, float)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 1:
            raise ValueError(f"waypoints must be (N, 3), got {pts.shape}")
        self.points = pts
        self.yaw = yaw
        self.hold = float(hold_s)
        lengths = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        self.durations = np.maximum(self.PEAK * lengths / speed_m_s, 1e-3)
        starts = [0.0]
        for d in self.durations:
            starts.append(starts[-1] + self.hold + d)
        self.starts = np.array(starts[:-1])  # start of each leg's motion (after the hold)
        self.starts = self.starts + self.hold
        self.end_time = starts[-1]

    def eval(self, t):
        t = np.atleast_1d(np.asarray(t, float))
        n = len(t)
        pos = np.repeat(self.points[-1][None, :], n, axis=0)
        vel = np.zeros((n, 3))
        acc = np.zeros((n, 3))
        if len(self.points) > 1:
            pos[t < self.starts[0]] = self.points[0]
            for i, (t0, d) in enumerate(zip(self.starts, self.durations, strict=True)):
                a, b = self.points[i], self.points[i + 1]
                m = t >= t0
                if i + 1 < len(self.starts):
                    m &= t < self.starts[i + 1]
                if not np.any(m):
                    continue
                tau = np.clip((t[m] - t0) / d, 0.0, 1.0)
                s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
                ds = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / d
                dds = (60 * tau - 180 * tau**2 + 120 * tau**3) / d**2
                pos[m] = a + s[:, None] * (b - a)
                vel[m] = ds[:, None] * (b - a)
                acc[m] = dds[:, None] * (b - a)
        return pos, vel, acc, np.zeros(n) + self.yaw


class HoldEnd(Path):
    """``inner`` until ``duration_s``, then its position at that time, at rest."""

    def __init__(self, inner: Path, duration_s: float):
        self.inner = inner
        self.duration = duration_s
        self.yaw = inner.yaw

    def eval(self, t):
        t = np.asarray(t, float)
        pos, vel, acc, yaw = self.inner.eval(np.minimum(t, self.duration))
        late = t >= self.duration
        vel[late] = 0.0
        acc[late] = 0.0
        return pos, vel, acc, yaw


def load_waypoints(path, yaw: float) -> WaypointPath:
    raw = read_toml(path)
    known = {"frame", "speed_m_s", "hold_s", "points"}
    for k in raw:
        if k not in known:
            raise ConfigError(k, f"unknown key (known: {', '.join(sorted(known))})", str(path))
    frame = raw.get("frame", "ned")
    if frame not in ("ned", "enu"):
        raise ConfigError("frame", f"must be ned or enu, got {frame!r}", str(path))
    speed = raw.get("speed_m_s", 0.5)
    if isinstance(speed, bool) or not isinstance(speed, int | float) or not speed > 0:
        raise ConfigError("speed_m_s", f"must be a positive number, got {speed!r}", str(path))
    hold = raw.get("hold_s", 0.0)
    if isinstance(hold, bool) or not isinstance(hold, int | float) or hold < 0:
        raise ConfigError("hold_s", f"must be a number >= 0, got {hold!r}", str(path))
    pts = raw.get("points")
    if not isinstance(pts, list) or not pts:
        raise ConfigError("points", "required: a list of [x, y, z] points", str(path))
    out = []
    for i, p in enumerate(pts):
        if (not isinstance(p, list) or len(p) != 3
                or not all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                           for v in p)):
            raise ConfigError(f"points[{i}]", f"expected 3 finite numbers, got {p!r}", str(path))
        out.append(ned_to_enu(p) if frame == "ned" else np.asarray(p, float))
    return WaypointPath(np.array(out), float(speed), float(hold), yaw)


def make_mission(scfg: ServiceConfig, cfg: RoamConfig) -> Path:
    """The un-anchored mission path (starts wherever its own t = 0 point is)."""
    kind = scfg.mission.kind
    if kind == "waypoints":
        if not scfg.mission.waypoint_file:
            raise ConfigError("mission.waypoint_file", "mission.kind = 'waypoints' needs a file",
                              scfg.source or None)
        path: Path = load_waypoints(scfg.resolve(scfg.mission.waypoint_file),
                                    math.radians(cfg.reference.yaw_deg))
    elif kind in ("identify", "autopilot"):
        # identify: hold the engage point, the manoeuvre is added to the setpoint; autopilot:
        # its waypoints are the source from the engagement on (mission_client.py)
        path = HoverPath((0.0, 0.0, 0.0), math.radians(cfg.reference.yaw_deg))
    else:
        ref = cfg.reference if kind == "preset" else dataclasses.replace(cfg.reference, kind=kind)
        path = make_path(ref)
    if scfg.mission.duration_s > 0:
        path = HoldEnd(path, scfg.mission.duration_s)
    return path


def anchored(path: Path, anchor_enu) -> OffsetPath:
    """The mission translated so that its t = 0 point is ``anchor_enu`` (the engage position)."""
    return OffsetPath(path, anchor_enu)
