"""Position targets at run time: SET_POSITION_TARGET_LOCAL_NED (and trajectories) in, the
reference the MPC flies out (without sockets; :class:`roam_mav.service.core.FlightCore`
carries it out).

Decoding (:func:`decode`, PX4's semantics, as PX4 reads SET_POSITION_TARGET_LOCAL_NED in OFFBOARD):

* addressed to our own system *and* component; a broadcast (0) is refused: it reaches the
  autopilot as well, which would fly it itself;
* from a sender in ``reference.sources`` (default the ground station, 255, and our own system);
* type_mask per NED axis: position, velocity, acceleration: position, velocity or acceleration
  alone, position + velocity, position + velocity + acceleration (the velocity and
  acceleration feed-forward along the position), velocity + acceleration; position +
  acceleration without velocity is refused, and so is the force bit; an axis given nothing
  holds where it is (at least one axis must give something); yaw (absolute) or yaw rate, or
  neither (the yaw held);
* frames MAV_FRAME_LOCAL_NED and MAV_FRAME_BODY_NED (velocity and acceleration rotated by the
  vehicle's attitude, position dropped, as PX4); any other frame refused with a STATUSTEXT;
* a value that is not finite, or a position beyond ``state.max_position_m``, drops the target.

Between samples the target is extrapolated from its own feed-forward (:class:`TargetPath`: p +
v t + a t^2 / 2), so the MPC's horizon sees where it goes, not a step. An axis given only as a
velocity (or acceleration) integrates it from where the governor's reference was when it
arrived. Every source goes through the geofence (clamped, counted, a STATUSTEXT) and the
reference governor (:mod:`roam_mav.reference.governor`), which starts from the measured state
at the engagement and at a jump of the target. Times are vehicle time (the states'
time_boot_ms) mapped to mission time, so that lockstep and real time agree.

Trajectories (``reference.input = "trajectory"``): TRAJECTORY_REPRESENTATION_WAYPOINTS
(:func:`decode_trajectory`: the same sender check, :func:`check_source`; the message has no
target fields) and the ``reference.trajectory_file`` CSV feed one queue
(:mod:`roam_mav.reference.trajectory`: interpolation, splice, the hold after the last point),
which is the governor's source like any other (:meth:`ReferenceInput.on_trajectory`).

Failure paths: a refused target changes nothing (the reference flown goes on); the stream
stopping for ``reference.timeout_s`` is a smooth stop (the governor's deceleration) and a hold
at the last target, with a STATUSTEXT; before any target the reference holds where the
vehicle was at the engagement.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink_common

from ..configio import ConfigError
from ..frames import (
    enu_to_ned,
    euler_enu_to_ned,
    euler_ned_to_enu,
    frd_to_flu,
    ned_rows_to_enu,
    ned_to_enu,
    rot_zyx,
    wrap_pi,
)
from ..paths import HoverPath, Path, acceleration_of_attitude
from ..reference.fence import Fence, FencedPath
from ..reference.governor import GovernedPath, GovernorLimits
from ..reference.trajectory import (
    Trajectory,
    TrajectoryFileError,
    TrajectoryPath,
    load_csv,
    splice,
    trim,
)
from .config import ReferenceConfig, ServiceConfig, parse_source

_m = mavlink_common
MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_NED = _m.MAV_FRAME_LOCAL_NED, _m.MAV_FRAME_BODY_NED
# POSITION_TARGET_TYPEMASK: the bits that ignore each axis of a group
IGNORE_POS = (_m.POSITION_TARGET_TYPEMASK_X_IGNORE, _m.POSITION_TARGET_TYPEMASK_Y_IGNORE,
              _m.POSITION_TARGET_TYPEMASK_Z_IGNORE)
IGNORE_VEL = (_m.POSITION_TARGET_TYPEMASK_VX_IGNORE, _m.POSITION_TARGET_TYPEMASK_VY_IGNORE,
              _m.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
IGNORE_ACC = (_m.POSITION_TARGET_TYPEMASK_AX_IGNORE, _m.POSITION_TARGET_TYPEMASK_AY_IGNORE,
              _m.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
FORCE_SET = _m.POSITION_TARGET_TYPEMASK_FORCE_SET
YAW_IGNORE = _m.POSITION_TARGET_TYPEMASK_YAW_IGNORE
YAW_RATE_IGNORE = _m.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
SEV_WARNING, SEV_INFO = _m.MAV_SEVERITY_WARNING, _m.MAV_SEVERITY_INFO
# TRAJECTORY_REPRESENTATION_WAYPOINTS: a point's command (MAV_CMD_NAV_WAYPOINT, or none given:
# 0 / UINT16_MAX as PX4's avoidance interface sent), and the time_usec above which it is Unix time
TRAJ_COMMANDS = (0, 16, 65535)
BOOT_TIME_MAX_US = 10 ** 15  # 31.7 years since boot; a Unix time (since 1970) is above
TRAJ_TEXTS = ("nonfinite", "malformed", "too_far", "time_base", "unsupported", "stale")


@dataclass
class Target:
    """One decoded target, world ENU; NaN where the type_mask ignores an axis."""
    t_s: float              # vehicle time it arrived (the latest state's)
    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    yaw: float = math.nan   # ENU, rad
    yaw_rate: float = math.nan


class Refused(Exception):
    """A target not taken; ``kind`` is the counter's name."""

    def __init__(self, kind: str, text: str):
        super().__init__(text)
        self.kind = kind


def check_address(target_system: int, target_component: int, own: tuple[int, int]) -> None:
    """:class:`Refused` unless a target is addressed to ``own``, system *and* component (a
    broadcast reaches the autopilot too, which would fly it itself)."""
    if (target_system, target_component) != own:
        kind = "broadcast" if target_system == 0 or target_component == 0 else "not_addressed"
        raise Refused(kind, f"target for {target_system}/{target_component}")


def check_source(m, sources, autopilot: tuple[int, int] | None) -> None:
    """:class:`Refused` unless ``m`` comes from one of ``sources`` and not from the autopilot
    (every reference input: targets and trajectories)."""
    src = (m.get_srcSystem(), m.get_srcComponent())
    if src == autopilot or not any(s == src[0] and (c is None or c == src[1]) for s, c in sources):
        raise Refused("foreign_source", f"target from {src[0]}/{src[1]} not in reference.sources")


def decode(m, own: tuple[int, int], sources, x: np.ndarray | None, t_s: float,
           max_position_m: float, autopilot: tuple[int, int] | None = None) -> Target:
    """SET_POSITION_TARGET_LOCAL_NED ``m`` -> :class:`Target`, or :class:`Refused`.
    ``sources``: parsed ``reference.sources`` ((sys, comp or None), 'own' resolved);
    ``x``: the latest state (attitude for MAV_FRAME_BODY_NED); ``autopilot``'s own messages
    are never targets."""
    check_address(m.target_system, m.target_component, own)
    check_source(m, sources, autopilot)
    mask = int(m.type_mask)
    if mask & FORCE_SET:
        raise Refused("unsupported", "target: force setpoints unsupported")
    frame = int(m.coordinate_frame)
    if frame not in (MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_NED):
        raise Refused("frame", f"target frame {frame} unsupported")
    vals = {"pos": (m.x, m.y, m.z), "vel": (m.vx, m.vy, m.vz), "acc": (m.afx, m.afy, m.afz)}
    bits = {"pos": IGNORE_POS, "vel": IGNORE_VEL, "acc": IGNORE_ACC}
    given = {k: np.array([not mask & bits[k][i] for i in range(3)]) for k in vals}
    if frame == MAV_FRAME_BODY_NED:
        given["pos"][:] = False  # PX4: position dropped in the body frame
    ned = {}
    for k in vals:
        v = np.array([float(c) for c in vals[k]])
        if not np.all(np.isfinite(v[given[k]])):
            raise Refused("nonfinite", f"target {k} not finite")
        ned[k] = np.where(given[k], v, math.nan)
    for i in range(3):
        if given["pos"][i] and given["acc"][i] and not given["vel"][i]:
            raise Refused("unsupported", f"target axis {'NED'[i]}: position + acceleration "
                          "without velocity unsupported")
    if np.any(np.abs(np.nan_to_num(ned["pos"])) > max_position_m):
        raise Refused("malformed", "target position beyond state.max_position_m")
    yaw = yaw_rate = math.nan
    if not mask & YAW_IGNORE:
        if not math.isfinite(m.yaw):
            raise Refused("nonfinite", "target yaw not finite")
        yaw = euler_ned_to_enu(0.0, 0.0, float(m.yaw))[2]
    elif not mask & YAW_RATE_IGNORE:
        if not math.isfinite(m.yaw_rate):
            raise Refused("nonfinite", "target yaw rate not finite")
        yaw_rate = -float(m.yaw_rate)  # about down -> about up
    if frame == MAV_FRAME_BODY_NED:
        for k in ("vel", "acc"):
            g = given[k]
            if np.any(g) and not np.all(g):
                raise Refused("unsupported", f"target: body-frame {k} must give all three axes")
        if x is None:
            raise Refused("no_state", "body-frame target before any state")
        R = rot_zyx(float(x[9]), float(x[10]), float(x[11]))  # body FLU -> world ENU
        out = {"pos": np.full(3, math.nan)}
        for k in ("vel", "acc"):
            out[k] = R @ frd_to_flu(ned[k]) if np.all(given[k]) else np.full(3, math.nan)
    else:
        out = {k: ned_to_enu(ned[k]) for k in ned}
    if not (np.any(~np.isnan(out["pos"])) or np.any(~np.isnan(out["vel"]))
            or np.any(~np.isnan(out["acc"]))):
        raise Refused("unsupported", "target gives no position, velocity or acceleration")
    return Target(t_s, out["pos"], out["vel"], out["acc"], yaw, yaw_rate)


def decode_trajectory(m, sources, max_position_m: float, dt_s: float,
                      autopilot: tuple[int, int] | None = None) -> Trajectory:
    """TRAJECTORY_REPRESENTATION_WAYPOINTS ``m`` -> :class:`Trajectory` (vehicle time, world
    ENU), or :class:`Refused`. The message has no target fields: only its sender is checked
    (``reference.sources``, never the autopilot). Time base: ``time_usec`` is the vehicle's
    time since boot (the clock of its time_boot_ms) of point 0; the message carries no time per
    point, so point i is at ``time_usec + i dt_s`` (``reference.trajectory_dt_s``). The first
    ``valid_points`` (1..5) points count; a point's position must be finite, its velocity and
    acceleration all three finite or all NaN (not given; an acceleration only with a
    velocity), its yaw and yaw rate finite or NaN; its command MAV_CMD_NAV_WAYPOINT (16), 0 or
    UINT16_MAX; a position beyond ``max_position_m`` is too far. The frame is
    MAV_FRAME_LOCAL_NED (the message's own)."""
    check_source(m, sources, autopilot)
    n = int(m.valid_points)
    if not 1 <= n <= 5:
        raise Refused("malformed", f"trajectory valid_points {n}, not 1..5")
    if int(m.time_usec) >= BOOT_TIME_MAX_US:
        raise Refused("time_base", "trajectory time_usec is not boot time")

    def rows(*names):
        return np.array([[float(v) for v in getattr(m, k)[:n]] for k in names]).T

    pos, vel, acc = rows("pos_x", "pos_y", "pos_z"), rows("vel_x", "vel_y", "vel_z"), \
        rows("acc_x", "acc_y", "acc_z")
    yaw, yaw_rate = rows("pos_yaw")[:, 0], rows("vel_yaw")[:, 0]
    for i in range(n):
        if not np.all(np.isfinite(pos[i])):
            raise Refused("nonfinite", f"trajectory point {i} position not finite")
        for name, a in (("velocity", vel[i]), ("acceleration", acc[i])):
            fin = np.isfinite(a)
            if np.any(np.isinf(a)) or (np.any(fin) and not np.all(fin)):
                raise Refused("nonfinite", f"trajectory point {i} {name} part NaN")
        if np.all(np.isfinite(acc[i])) and not np.all(np.isfinite(vel[i])):
            raise Refused("unsupported", f"trajectory point {i}: acceleration without velocity")
        if math.isinf(yaw[i]) or math.isinf(yaw_rate[i]):
            raise Refused("nonfinite", f"trajectory point {i} yaw not finite")
        if int(m.command[i]) not in TRAJ_COMMANDS:
            raise Refused("unsupported", f"trajectory point {i} command {int(m.command[i])}")
        if np.any(np.abs(pos[i]) > max_position_m):
            raise Refused("too_far", f"trajectory point {i} beyond state.max_position_m")
    t = int(m.time_usec) / 1e6 + dt_s * np.arange(n)
    yaw_enu = wrap_pi(math.pi / 2 - yaw)  # NaN stays NaN
    return Trajectory(t, ned_rows_to_enu(pos), ned_rows_to_enu(vel), ned_rows_to_enu(acc),
                      yaw_enu, -yaw_rate)


def load_trajectory_file(scfg: ServiceConfig) -> Trajectory | None:
    """``reference.trajectory_file`` (relative to the config file), or None; a file that cannot
    be flown is a :class:`ConfigError` naming the file, the line and the column."""
    name = scfg.reference.trajectory_file
    if not name:
        return None
    try:
        return load_csv(scfg.resolve(name), scfg.state.max_position_m)
    except TrajectoryFileError as e:
        raise ConfigError("reference.trajectory_file", str(e), scfg.source or None) from None


class TargetPath(Path):
    """A target extrapolated from its feed-forward: per axis p + v tau + a tau^2 / 2 from its
    mission time ``t0``; an axis without position starts where ``base_pos`` (the governor's
    reference at t0) is, without velocity too at ``base_vel``. Yaw: the target's, or ``base_yaw``
    turned at its yaw rate, or held."""

    def __init__(self, tg: Target, t0: float, base_pos, base_vel, base_yaw: float):
        self.t0 = t0
        has_p = ~np.isnan(tg.pos)
        has_v = ~np.isnan(tg.vel)
        self.p = np.where(has_p, tg.pos, base_pos)
        self.v = np.where(has_v, tg.vel, np.where(has_p, 0.0, base_vel))
        self.a = np.nan_to_num(tg.acc)
        self.yaw0 = tg.yaw if not math.isnan(tg.yaw) else base_yaw
        self.yaw_rate = 0.0 if math.isnan(tg.yaw_rate) else tg.yaw_rate
        self.yaw = self.yaw0

    def eval(self, t):
        tau = (np.atleast_1d(np.asarray(t, float)) - self.t0)[:, None]
        pos = self.p + self.v * tau + self.a * tau ** 2 / 2
        vel = self.v + self.a * tau
        acc = np.zeros_like(pos) + self.a
        return pos, vel, acc, self.yaw0 + self.yaw_rate * tau[:, 0]

    def at(self, t: float):
        pos, vel, acc, yaw = self.eval(np.array([t]))
        return pos[0], vel[0], acc[0], float(yaw[0])


class ReferenceInput:
    """The reference the controller flies: one source at a time (the mission, the latest
    target, or a hold), through the fence and the governor. The service calls
    :meth:`engage`, :meth:`on_target` and :meth:`on_tick`; each returns the new path for
    ``Controller.path`` when it changes (else None); STATUSTEXTs wait in :attr:`texts`."""

    def __init__(self, cfg: ReferenceConfig, own: tuple[int, int], autopilot: tuple[int, int],
                 ts: float, max_position_m: float, g: float = 9.81,
                 trajectory: Trajectory | None = None):
        self.cfg = cfg
        self.g = g
        self.own = own
        self.ts = ts
        self.max_position_m = max_position_m
        self.sources = [(own[0] if s == "own" else s, c) for s, c in map(parse_source, cfg.sources)]
        self.autopilot = autopilot
        self.limits = GovernorLimits(cfg.speed_max_m_s, cfg.accel_max_m_s2, cfg.jerk_max_m_s3,
                                     cfg.yaw_rate_max_rad_s, cfg.bandwidth_rad_s)
        self.counters: Counter = Counter()
        self.texts: list[tuple[str, int]] = []
        self._last_text: dict[str, float] = {}
        self.fence = Fence("none")
        self.path: Path | None = None       # what the controller flies
        self.source: Path | None = None     # the source in force (fenced), for the echo
        self.last: Target | None = None     # the latest accepted target
        self.following = False              # the stream's target is in force (not a hold)
        self.engaged = False
        self.mission_time = None            # vehicle time -> mission time (Engagement's)
        self._fence_seen = 0
        self.next_echo = -math.inf
        # input = trajectory: the file's trajectory (its own times and positions, ENU) and the
        # queue (vehicle time) that messages splice into (roam_mav/reference/trajectory.py)
        self.traj_file = trajectory
        self.queue: Trajectory | None = None
        self.traj_counters: Counter = Counter()
        self._traj_ended = False

    # -- helpers -----------------------------------------------------------------------------
    def _text(self, kind: str, text: str, t_s: float, severity: int = SEV_WARNING) -> None:
        if t_s - self._last_text.get(kind, -math.inf) >= self.cfg.statustext_every_s:
            self._last_text[kind] = t_s
            self.texts.append((f"roam-mav: {text}"[:50], severity))

    def make_fence(self, anchor_enu) -> Fence:
        c = self.cfg
        if c.fence == "none":
            return Fence("none")
        o = np.asarray(anchor_enu, float) if c.fence_origin == "engage" else np.zeros(3)
        # NED ranges -> ENU: east = x, north = y, up = -down
        lo = o + np.array([c.fence_east_m[0], c.fence_north_m[0], -c.fence_down_m[1]])
        hi = o + np.array([c.fence_east_m[1], c.fence_north_m[1], -c.fence_down_m[0]])
        if c.fence == "box":
            return Fence("box", lo, hi)
        return Fence("cylinder", lo, hi, center=o[:2], radius=c.fence_radius_m)

    def _govern(self, source: Path, t: float, pos, vel, acc=None, yaw=None) -> Path:
        fenced = FencedPath(source, self.fence)
        self.source = fenced
        self._fence_seen = 0
        if not self.cfg.governor:
            self.path = fenced
        else:
            self.path = GovernedPath(fenced, self.limits, t, pos, vel, acc, yaw, self.ts)
        return self.path

    def measured_accel(self, x: np.ndarray) -> np.ndarray:
        """Where the governor's acceleration starts: what the vehicle's tilt gives (a vehicle
        braking or accelerating as it is engaged keeps doing so), within the limit."""
        a = acceleration_of_attitude(float(x[9]), float(x[10]), float(x[11]), self.g)
        n = float(np.linalg.norm(a))
        lim = self.cfg.accel_max_m_s2
        return a * (lim / n) if n > lim else a

    def _now_state(self, t: float):
        """The governor's reference at mission time t (pos, vel, acc, yaw)."""
        if isinstance(self.path, GovernedPath):
            return self.path.state_at(t)
        pos, vel, acc, yaw = self.path.eval(np.array([t]))
        return pos[0], vel[0], acc[0], float(yaw[0])

    # -- events ------------------------------------------------------------------------------
    def engage(self, mission: Path | None, t: float, x: np.ndarray, anchor_enu, mission_time,
               t_s: float) -> Path:
        """Engaged at mission time t from state x: the mission (input = mission), else the
        latest target if still fresh, else a hold where the vehicle is. The governor starts
        from x's position and velocity."""
        self.engaged = True
        self.mission_time = mission_time
        self._t_s_now = t_s
        self.fence = self.make_fence(anchor_enu)
        self.next_echo = -math.inf
        if self.cfg.input == "mission":
            src = mission
        elif self.cfg.input == "trajectory":
            if self.traj_file is not None:  # the file, from mission time 0 (in vehicle time)
                off = np.asarray(anchor_enu, float) if self.cfg.trajectory_origin == "engage" \
                    else np.zeros(3)
                self.queue = self.traj_file.shifted(t_s - t, off)
                self.traj_counters["file_queued"] += 1
            self._traj_ended = False
            if self.queue is not None and self.queue.t_end >= t_s - self.cfg.timeout_s:
                src = self._traj_path(float(x[11]))
                self.following = True
            else:
                src = HoverPath(x[:3], float(x[11]))
                self.following = False
        else:
            src = None
            tg = self.last
            if tg is not None and self._t_s_now - tg.t_s <= self.cfg.timeout_s:
                src = TargetPath(tg, mission_time(tg.t_s), x[:3], x[3:6], float(x[11]))
                self.following = True
            if src is None:
                src = HoverPath(x[:3], float(x[11]))
                self.following = False
        return self._govern(src, t, x[:3], x[3:6], self.measured_accel(x), float(x[11]))

    def disengage(self) -> None:
        self.engaged = False

    _t_s_now = 0.0

    def on_target(self, m, x: np.ndarray | None, t_s: float | None) -> Path | None:
        """A SET_POSITION_TARGET_LOCAL_NED (from anyone); ``t_s`` the latest state's vehicle
        time. The new path when it changes the reference flown."""
        if m.get_type() == "TRAJECTORY_REPRESENTATION_WAYPOINTS":
            return self.on_trajectory(m, x, t_s)
        self.counters["received"] += 1
        if t_s is None:
            self.counters["no_state"] += 1
            return None
        self._t_s_now = t_s
        try:
            tg = decode(m, self.own, self.sources, x, t_s, self.max_position_m, self.autopilot)
        except Refused as e:
            self.counters[e.kind] += 1
            if e.kind in ("frame", "unsupported", "nonfinite", "malformed"):
                self._text(e.kind, str(e), t_s)
            return None
        # the speed limit on the feed-forward
        if not np.any(np.isnan(tg.vel)):
            sp = float(np.linalg.norm(tg.vel))
            if sp > self.cfg.speed_max_m_s:
                tg.vel = tg.vel * (self.cfg.speed_max_m_s / sp)
                self.counters["speed_clamped"] += 1
                self._text("speed", f"target speed {sp:.1f} clamped", t_s)
        else:
            lim = self.cfg.speed_max_m_s
            g = ~np.isnan(tg.vel)
            if np.any(np.abs(tg.vel[g]) > lim):
                tg.vel[g] = np.clip(tg.vel[g], -lim, lim)
                self.counters["speed_clamped"] += 1
                self._text("speed", "target speed clamped", t_s)
        if not np.any(np.isnan(tg.pos)) and self.engaged:
            _, _, _, out = self.fence.clamp(tg.pos)
            if out[0]:
                self.counters["fence_clamped"] += 1
                self._text("fence", "target outside the fence: clamped", t_s)
        self.counters["accepted"] += 1
        self.last = tg
        if not self.engaged or self.cfg.input != "stream":
            if self.engaged:
                self.counters["ignored_mission"] += 1
            return None
        t = self.mission_time(t_s)
        pos, vel, acc, yaw = self._now_state(t)
        return self._follow(TargetPath(tg, t, pos, vel, yaw), t, x, t_s,
                            "target stream: following", (pos, vel, acc, yaw))

    def _follow(self, src: Path, t: float, x, t_s: float, text: str, now=None) -> Path:
        """A new source at mission time t: the governor goes on from its reference, or from
        the measured state ``x`` when the source jumps (further than ``jump_m`` from where the
        previous one is at t); ``now``: the governor's reference at t, if known."""
        pos, vel, acc, yaw = self._now_state(t) if now is None else now
        jump = False
        if self.source is not None:
            p_new = FencedPath(src, self.fence).eval(np.array([t]))[0][0]
            p_old = self.source.eval(np.array([t]))[0][0]
            jump = float(np.linalg.norm(p_new - p_old)) > self.cfg.jump_m
        if not self.following:
            self._text("stream", text, t_s, SEV_INFO)
        self.following = True
        if jump and x is not None:
            self.counters["jumps"] += 1
            return self._govern(src, t, x[:3], x[3:6], self.measured_accel(x), yaw)
        return self._govern(src, t, pos, vel, acc, yaw)

    def _traj_path(self, yaw: float) -> TrajectoryPath:
        """The queue as a path in mission time (yaw held at ``yaw`` until a point gives one);
        its stop after the last point within 0.8 x the governor's limits."""
        shift = self._t_s_now - self.mission_time(self._t_s_now)
        return TrajectoryPath(self.queue, shift, yaw, 0.8 * self.cfg.accel_max_m_s2,
                              0.8 * self.cfg.jerk_max_m_s3)

    def on_trajectory(self, m, x: np.ndarray | None, t_s: float | None) -> Path | None:
        """A TRAJECTORY_REPRESENTATION_WAYPOINTS (from anyone): decoded, spliced into the queue
        at its first point's time; the new path when it changes the reference flown."""
        c = self.traj_counters
        c["received"] += 1
        if t_s is None:
            c["no_state"] += 1
            return None
        self._t_s_now = t_s
        try:
            tr = decode_trajectory(m, self.sources, self.max_position_m,
                                   self.cfg.trajectory_dt_s, self.autopilot)
            if tr.t_end < t_s - self.cfg.timeout_s:
                raise Refused("stale", f"trajectory ended {t_s - tr.t_end:.1f} s ago")
        except Refused as e:
            c[e.kind] += 1
            if e.kind in TRAJ_TEXTS:
                self._text("traj_" + e.kind, str(e), t_s)
            return None
        if self.engaged and np.any(self.fence.clamp(tr.pos)[3]):
            c["fence_clamped"] += 1
            self._text("traj_fence", "trajectory outside the fence: clamped", t_s)
        c["accepted"] += 1
        self.queue, how = splice(self.queue, tr)
        c[how] += 1
        self.queue = trim(self.queue, t_s - 1.0)
        self._traj_ended = False
        if not self.engaged or self.cfg.input != "trajectory":
            if self.engaged:
                c["ignored_input"] += 1
            return None
        t = self.mission_time(t_s)
        now = self._now_state(t)
        return self._follow(self._traj_path(now[3]), t, x, t_s, "trajectory: following", now)

    def summary(self) -> dict:
        """The counters for the summary: the targets', and the trajectories' under
        ``trajectory``."""
        out = dict(self.counters)
        if self.traj_counters or self.cfg.input == "trajectory":
            out["trajectory"] = dict(self.traj_counters)
        return out

    def on_tick(self, t_s: float | None) -> Path | None:
        """Vehicle time ``t_s`` (the latest state's): the stream's timeout, the fence's counter
        for sources that are paths (the mission)."""
        if t_s is None or not self.engaged:
            return None
        self._t_s_now = t_s
        src = self.source
        if isinstance(src, FencedPath) and src.clamped > self._fence_seen:
            self._fence_seen = src.clamped
            if self.cfg.input in ("mission", "trajectory"):
                self.counters["fence_clamped"] += 1
                self._text("fence", f"{self.cfg.input} outside the fence: clamped", t_s)
        if self.cfg.input == "trajectory":
            if (self.following and self.queue is not None and not self._traj_ended
                    and t_s > self.queue.t_end):
                self._traj_ended = True
                self.traj_counters["ended"] += 1
                self._text("traj_end", "trajectory ended: hold its last point", t_s, SEV_INFO)
            return None
        if self.cfg.input != "stream" or not self.following or self.last is None:
            return None
        if t_s - self.last.t_s <= self.cfg.timeout_s:
            return None
        self.following = False
        self.counters["timeouts"] += 1
        self._text("timeout", f"target stream lost {self.cfg.timeout_s:.1f} s: hold", t_s)
        t = self.mission_time(t_s)
        pos, vel, acc, yaw = self._now_state(t)
        hold = self.last.pos
        hold = np.where(np.isnan(hold), pos, hold)  # axes without a position: where it stops
        return self._govern(HoverPath(hold, yaw), t, pos, vel, acc, yaw)

    def follow(self, source: Path, t_s: float) -> Path | None:
        """A new source from a path-like input (the next waypoint of the autopilot's mission,
        mission_client.py) at vehicle time ``t_s``: the governor goes on from where its
        reference is (no jump: the legs join smoothly). The new path, or None if not engaged."""
        if not self.engaged or self.path is None:
            return None
        self._t_s_now = t_s
        t = self.mission_time(t_s)
        pos, vel, acc, yaw = self._now_state(t)
        return self._govern(source, t, pos, vel, acc, yaw)

    def echo(self, t: float, t_s: float):
        """The active target at mission time t for POSITION_TARGET_LOCAL_NED, when due
        (``echo_hz``, vehicle time): (pos_ned, vel_ned, acc_ned, yaw_ned), else None."""
        if not self.cfg.echo_hz or self.source is None or t_s < self.next_echo:
            return None
        self.next_echo = max(self.next_echo + 1.0 / self.cfg.echo_hz, t_s)
        pos, vel, acc, yaw = self.source.eval(np.array([t]))
        return (enu_to_ned(pos[0]), enu_to_ned(vel[0]), enu_to_ned(acc[0]),
                euler_enu_to_ned(0.0, 0.0, float(yaw[0]))[2])
