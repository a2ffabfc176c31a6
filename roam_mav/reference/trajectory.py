"""Trajectories: time-stamped points (position, optionally velocity, acceleration, yaw, yaw
rate) in a queue, interpolated to any time (the control grid, the MPC's horizon), spliced when a
newer one comes, and the last point held.

Interpolation, per segment between two consecutive points, with what *both* ends give:

* position, velocity and acceleration: the quintic Hermite polynomial (C2: position, velocity
  and acceleration continuous at the knots; exact for any polynomial of degree <= 5);
* position and velocity: the cubic Hermite polynomial (C1; exact for degree <= 3), its
  acceleration the polynomial's own;
* position only: linear (C0; its velocity the segment's slope, its acceleration zero: the
  governor smooths the corners).

Yaw (world ENU, rad): between two points that give it, the cubic Hermite on the shorter way
round when both give a yaw rate, else linear; a point without a yaw holds the previous one
(``base_yaw`` before the first that gives one).

Before the first point the reference is the first point's position at rest. After the last
point the reference holds the last point's position and yaw: when the last point gives a
velocity (and acceleration) that are not zero, a quintic from its (p, v, a) to (p, 0, 0) over
the shortest ``T = 0.5 s x 1.25^k`` whose acceleration and jerk stay within ``stop_accel`` and
``stop_jerk`` (the governor's limits x 0.8) brings them to zero smoothly: the reference passes
the point (by about 0.2 v T) and comes back to it, continuous in position, velocity and
acceleration, so that the governor stays on it and the MPC's horizon previews the stop. A
trajectory that ends at rest is held at once.

Queue (:func:`splice`): a newer trajectory whose first point is after the queued one's first
point keeps the queued points *before* its first point and replaces the rest ("spliced"); one
that starts at or before the queued one's start replaces it ("replaced"). :func:`trim` drops
points older than a time but the one segment that contains it (the service runs for hours).

CSV files (:func:`load_csv`): a header naming the columns, one point per line::

    t,x,y,z,vx,vy,vz,ax,ay,az,yaw
    0.0,0,0,0,0,0,0,0,0,0,0
    2.0,1,0,-0.5,...

``t`` (s, from the engagement, strictly increasing, >= 0) and ``x, y, z`` (NED m) are
required; ``vx, vy, vz`` (m/s) and ``ax, ay, az`` (m/s^2) come as groups of three
(acceleration only with velocity); ``yaw`` (NED rad, clockwise from north) and ``yaw_rate``
(rad/s, needs ``yaw``) are optional. A column given has a finite number on every line. Blank
lines and lines starting with ``#`` are skipped. Errors (:class:`TrajectoryFileError`) name the
file, the line and the column.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass

import numpy as np

from ..frames import ned_rows_to_enu, wrap_pi
from ..paths import Path


@dataclass
class Trajectory:
    """Points in one time base (s), world ENU; NaN rows of ``vel``/``acc`` and NaN entries of
    ``yaw``/``yaw_rate``: not given."""
    t: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    yaw: np.ndarray
    yaw_rate: np.ndarray

    def __post_init__(self):
        self.t = np.asarray(self.t, float).reshape(-1)
        n = len(self.t)
        if n < 1:
            raise ValueError("a trajectory needs at least one point")

        def arr(a, shape):
            a = np.full(shape, math.nan) if a is None else np.array(a, float)
            if a.shape != shape:
                raise ValueError(f"trajectory field of shape {a.shape}, expected {shape}")
            return a

        self.pos = arr(self.pos, (n, 3))
        self.vel = arr(self.vel, (n, 3))
        self.acc = arr(self.acc, (n, 3))
        self.yaw = arr(self.yaw, (n,))
        self.yaw_rate = arr(self.yaw_rate, (n,))
        if n > 1 and not np.all(np.diff(self.t) > 0):
            raise ValueError("trajectory times must increase strictly")
        if not (np.all(np.isfinite(self.t)) and np.all(np.isfinite(self.pos))):
            raise ValueError("trajectory times and positions must be finite")

    def __len__(self) -> int:
        return len(self.t)

    @property
    def t_end(self) -> float:
        return float(self.t[-1])

    def has_vel(self) -> np.ndarray:
        return np.all(np.isfinite(self.vel), axis=1)

    def has_acc(self) -> np.ndarray:
        return np.all(np.isfinite(self.acc), axis=1) & self.has_vel()

    def take(self, idx) -> Trajectory:
        return Trajectory(self.t[idx], self.pos[idx], self.vel[idx], self.acc[idx], self.yaw[idx],
                          self.yaw_rate[idx])

    def shifted(self, dt: float = 0.0, dp=(0.0, 0.0, 0.0)) -> Trajectory:
        """Times + dt, positions + dp (the file's relative times and positions placed)."""
        return Trajectory(self.t + dt, self.pos + np.asarray(dp, float), self.vel, self.acc,
                          self.yaw, self.yaw_rate)


def concat(a: Trajectory, b: Trajectory) -> Trajectory:
    return Trajectory(np.concatenate([a.t, b.t]), np.vstack([a.pos, b.pos]),
                      np.vstack([a.vel, b.vel]), np.vstack([a.acc, b.acc]),
                      np.concatenate([a.yaw, b.yaw]), np.concatenate([a.yaw_rate, b.yaw_rate]))


def splice(old: Trajectory | None, new: Trajectory) -> tuple[Trajectory, str]:
    """``new`` into the queue ``old`` at ``new``'s start: (queue, "spliced" | "replaced")."""
    if old is None or new.t[0] <= old.t[0]:
        return new, "replaced"
    keep = np.flatnonzero(old.t < new.t[0])
    return concat(old.take(keep), new), "spliced"


def trim(traj: Trajectory, t_from: float) -> Trajectory:
    """Points from the last one at or before ``t_from`` on (what evaluating at >= t_from needs)."""
    i = int(np.searchsorted(traj.t, t_from, side="right")) - 1
    return traj if i <= 0 else traj.take(slice(i, None))


def hermite(h, p0, v0, a0, p1, v1, a1, order) -> np.ndarray:
    """(M, 6, 3) coefficients c_k of sum c_k tau^k on [0, h] through (p0, v0, a0) at 0 and
    (p1, v1, a1) at h, per segment (h (M,), the rest (M, 3)): order 5 (quintic, all given), 3
    (cubic, p and v; a unused) or 1 (linear, p only), per segment or one for all."""
    h = np.asarray(h, float).reshape(-1, 1)
    m = len(h)

    def rows(v):
        return np.broadcast_to(np.nan_to_num(np.asarray(v, float)), (m, 3))

    p0, p1 = rows(p0), rows(p1)
    dp = p1 - p0
    V0, V1 = rows(v0) * h, rows(v1) * h
    A0, A1 = rows(a0) * h * h, rows(a1) * h * h
    order = np.broadcast_to(np.asarray(order), (m,))[:, None]
    q, c3 = order == 5, order == 3
    s = np.zeros((m, 6, 3))
    s[:, 0] = p0
    s[:, 1] = np.where(order == 1, dp, V0)
    s[:, 2] = np.where(q, A0 / 2, np.where(c3, 3 * dp - 2 * V0 - V1, 0.0))
    s[:, 3] = np.where(q, 10 * dp - 6 * V0 - 4 * V1 - (3 * A0 - A1) / 2,
                       np.where(c3, -2 * dp + V0 + V1, 0.0))
    s[:, 4] = np.where(q, -15 * dp + 8 * V0 + 7 * V1 + (3 * A0 - 2 * A1) / 2, 0.0)
    s[:, 5] = np.where(q, 6 * dp - 3 * V0 - 3 * V1 - (A0 - A1) / 2, 0.0)
    return s / (h[:, :, None] ** np.arange(6)[None, :, None])


_K = np.arange(6)


def _poly(C: np.ndarray, tau: np.ndarray):
    """Position, velocity, acceleration, jerk of (M, 6, 3) coefficients at (M,) tau."""
    T = tau[:, None] ** _K  # (M, 6)
    pos = np.einsum("mk,mkc->mc", T, C)
    T1 = np.zeros_like(T)
    T1[:, 1:] = T[:, :-1] * _K[1:]
    vel = np.einsum("mk,mkc->mc", T1, C)
    T2 = np.zeros_like(T)
    T2[:, 2:] = T[:, :-2] * (_K[2:] * (_K[2:] - 1))
    acc = np.einsum("mk,mkc->mc", T2, C)
    T3 = np.zeros_like(T)
    T3[:, 3:] = T[:, :-3] * (_K[3:] * (_K[3:] - 1) * (_K[3:] - 2))
    jerk = np.einsum("mk,mkc->mc", T3, C)
    return pos, vel, acc, jerk


_STOP_T = 0.5 * 1.25 ** np.arange(40)   # the stop's candidate durations (0.5 s .. 3 h)
_STOP_S = np.linspace(0.0, 1.0, 41)      # where each is checked (fractions of it)
# the stop from (v, a) to rest at the same point over T, in s = tau / T: its acceleration is
# v / T f_v(s) + a f_a(s) and its jerk v / T^2 g_v(s) + a / T g_a(s), with f, g the second and
# third derivatives of the quintic Hermite's weights of V0 = v T and A0 = a T^2
_W_V = np.polynomial.Polynomial([0, 1, 0, -6, 8, -3])
_W_A = np.polynomial.Polynomial([0, 0, 0.5, -1.5, 1.5, -0.5])
_F_V, _F_A = _W_V.deriv(2)(_STOP_S), _W_A.deriv(2)(_STOP_S)
_G_V, _G_A = _W_V.deriv(3)(_STOP_S), _W_A.deriv(3)(_STOP_S)


def stop_segment(p, v, a, stop_accel: float, stop_jerk: float):
    """(T, (6, 3) coefficients): the quintic from (p, v, a) back to (p, 0, 0) over the shortest
    candidate T whose acceleration and jerk stay within the limits (all checked at once)."""
    v = np.nan_to_num(np.asarray(v, float))
    a = np.nan_to_num(np.asarray(a, float))
    if not (np.any(v) or np.any(a)):
        return 0.0, None
    T = _STOP_T[:, None, None]
    acc = v * _F_V[None, :, None] / T + a * _F_A[None, :, None]
    jerk = v * _G_V[None, :, None] / T ** 2 + a * _G_A[None, :, None] / T
    ok = np.flatnonzero((np.linalg.norm(acc, axis=2).max(axis=1) <= stop_accel)
                        & (np.linalg.norm(jerk, axis=2).max(axis=1) <= stop_jerk))
    k = int(ok[0]) if len(ok) else len(_STOP_T) - 1
    T = float(_STOP_T[k])
    return T, hermite(T, p, v, a, p, np.zeros(3), np.zeros(3), 5)[0]


class TrajectoryPath(Path):
    """A :class:`Trajectory` as a :class:`roam_mav.paths.Path`: ``eval(t)`` at the trajectory's
    time ``t + shift`` (the service's mission time -> the queue's vehicle time)."""

    def __init__(self, traj: Trajectory, shift: float = 0.0, base_yaw: float = 0.0,
                 stop_accel: float = 1.2, stop_jerk: float = 4.0):
        self.traj = traj
        self.shift = float(shift)
        n = len(traj)
        hv, ha = traj.has_vel(), traj.has_acc()
        order = np.where(ha, 5, np.where(hv, 3, 1))
        h = np.diff(traj.t)
        self.C = (hermite(h, traj.pos[:-1], traj.vel[:-1], traj.acc[:-1], traj.pos[1:],
                          traj.vel[1:], traj.acc[1:], np.minimum(order[:-1], order[1:]))
                  if n > 1 else np.zeros((0, 6, 3)))
        # yaw: filled forward (base_yaw before the first given), unwrapped along the points
        given = np.isfinite(traj.yaw)
        idx = np.maximum.accumulate(np.where(given, np.arange(n), -1))
        filled = np.where(idx >= 0, traj.yaw[np.maximum(idx, 0)], float(base_yaw))
        unw = filled[0] + np.concatenate([[0.0], np.cumsum(wrap_pi(np.diff(filled)))])
        self.yaw_knots = unw
        # per segment: linear, or the cubic Hermite where both ends give a yaw and its rate
        rate_ok = given & np.isfinite(traj.yaw_rate)
        both = rate_ok[:-1] & rate_ok[1:]
        d = np.diff(unw)
        r0 = np.where(both, np.nan_to_num(traj.yaw_rate[:-1]), 0.0)
        r1 = np.where(both, np.nan_to_num(traj.yaw_rate[1:]), 0.0)
        hs = np.where(h > 0, h, 1.0)
        self.Y = np.column_stack([unw[:-1], np.where(both, r0, d / hs),
                                  np.where(both, (3 * d - 2 * r0 * hs - r1 * hs) / hs ** 2, 0.0),
                                  np.where(both, (-2 * d + r0 * hs + r1 * hs) / hs ** 3, 0.0)])
        self.yaw = float(unw[0])
        end_v = traj.vel[-1] if hv[-1] else np.zeros(3)
        end_a = traj.acc[-1] if ha[-1] else np.zeros(3)
        if order[-1] == 1 or n == 1:  # position only at the end: no derivative to bring down
            end_v = end_a = np.zeros(3)
        elif order[-1] == 3:
            # the cubic's own acceleration at the last point (continuous into the stop)
            end_a = _poly(self.C[-1:], np.array([traj.t[-1] - traj.t[-2]]))[2][0]
        self.stop_T, self.stop_C = stop_segment(traj.pos[-1], end_v, end_a, stop_accel, stop_jerk)

    @property
    def t_end(self) -> float:
        """Mission time of the last point."""
        return self.traj.t_end - self.shift

    @property
    def t_rest(self) -> float:
        """Mission time from which the last point is held at rest."""
        return self.t_end + self.stop_T

    def eval(self, t):
        t = np.atleast_1d(np.asarray(t, float)) + self.shift
        tr = self.traj
        m = len(t)
        pos = np.repeat(tr.pos[-1][None], m, axis=0)
        vel = np.zeros((m, 3))
        acc = np.zeros((m, 3))
        yaw = np.full(m, self.yaw_knots[-1])
        k = np.searchsorted(tr.t, t, side="right") - 1
        before = k < 0
        pos[before] = tr.pos[0]
        yaw[before] = self.yaw_knots[0]
        mid = (k >= 0) & (k < len(tr) - 1)
        if np.any(mid):
            kk = k[mid]
            tau = t[mid] - tr.t[kk]
            pos[mid], vel[mid], acc[mid], _ = _poly(self.C[kk], tau)
            Y = self.Y[kk]
            yaw[mid] = Y[:, 0] + tau * (Y[:, 1] + tau * (Y[:, 2] + tau * Y[:, 3]))
        if self.stop_C is not None:
            st = (k >= len(tr) - 1) & (t - tr.t[-1] < self.stop_T)
            if np.any(st):
                tau = t[st] - tr.t[-1]
                pos[st], vel[st], acc[st], _ = _poly(np.repeat(self.stop_C[None], len(tau), 0), tau)
        return pos, vel, acc, yaw


# -- CSV ---------------------------------------------------------------------------------------
COLUMNS = ("t", "x", "y", "z", "vx", "vy", "vz", "ax", "ay", "az", "yaw", "yaw_rate")
GROUPS = (("x", "y", "z"), ("vx", "vy", "vz"), ("ax", "ay", "az"))


class TrajectoryFileError(ValueError):
    """A trajectory file that cannot be flown: ``file``, ``line`` (1-based, 0: the file as a
    whole), ``column`` (its name, or None) and what is wrong."""

    def __init__(self, file, line: int, column: str | None, message: str):
        self.file, self.line, self.column, self.message = str(file), line, column, message
        where = f"{file}" + (f":{line}" if line else "") + (f": column {column}" if column else "")
        super().__init__(f"{where}: {message}")


def load_csv(path, max_position_m: float = math.inf) -> Trajectory:
    """The CSV trajectory file ``path`` (times as in the file, positions NED -> world ENU)."""
    try:
        with open(path, newline="") as fh:
            text = fh.read()
    except OSError as e:
        raise TrajectoryFileError(path, 0, None, f"cannot read: {e.strerror or e}") from None
    rows = []
    header = None
    for lineno, row in enumerate(csv.reader(text.splitlines()), start=1):
        cells = [c.strip() for c in row]
        if not cells or all(not c for c in cells) or cells[0].startswith("#"):
            continue
        if header is None:
            header = cells
            hline = lineno
            continue
        rows.append((lineno, cells))
    if header is None:
        raise TrajectoryFileError(path, 0, None, "empty: a header line (t,x,y,z,...) and points "
                                  "expected")
    for i, name in enumerate(header):
        if name not in COLUMNS:
            raise TrajectoryFileError(path, hline, name or f"#{i + 1}", "unknown column (known: "
                                      + ",".join(COLUMNS) + ")")
        if header.index(name) != i:
            raise TrajectoryFileError(path, hline, name, "given twice")
    cols = set(header)
    for need in ("t", "x", "y", "z"):
        if need not in cols:
            raise TrajectoryFileError(path, hline, need, "missing (t,x,y,z are required)")
    for g in GROUPS[1:]:
        got = [c for c in g if c in cols]
        if got and len(got) < 3:
            miss = next(c for c in g if c not in cols)
            raise TrajectoryFileError(path, hline, miss, f"missing: {','.join(g)} come together")
    if "ax" in cols and "vx" not in cols:
        raise TrajectoryFileError(path, hline, "ax", "acceleration needs vx,vy,vz too")
    if "yaw_rate" in cols and "yaw" not in cols:
        raise TrajectoryFileError(path, hline, "yaw_rate", "needs a yaw column too")
    if not rows:
        raise TrajectoryFileError(path, 0, None, "no points after the header")
    vals = np.empty((len(rows), len(header)))
    for r, (lineno, cells) in enumerate(rows):
        if len(cells) != len(header):
            raise TrajectoryFileError(path, lineno, None, f"{len(cells)} fields, the header has "
                                      f"{len(header)}")
        for c, (name, cell) in enumerate(zip(header, cells, strict=True)):
            try:
                v = float(cell)
            except ValueError:
                v = math.nan
            if not math.isfinite(v):
                raise TrajectoryFileError(path, lineno, name, f"{cell!r} is not a finite number")
            vals[r, c] = v
        t = vals[r, header.index("t")]
        if t < 0:
            raise TrajectoryFileError(path, lineno, "t", f"{t:g} s is before the engagement (t >= 0)")
        if r and not t > vals[r - 1, header.index("t")]:
            raise TrajectoryFileError(path, lineno, "t", f"{t:g} s does not increase (the line "
                                      f"before: {vals[r - 1, header.index('t')]:g} s)")
        for name in ("x", "y", "z"):
            if abs(vals[r, header.index(name)]) > max_position_m:
                raise TrajectoryFileError(path, lineno, name, "beyond state.max_position_m "
                                          f"({max_position_m:g} m)")

    def col(name):
        return vals[:, header.index(name)] if name in cols else np.full(len(rows), math.nan)

    def enu(names):
        return ned_rows_to_enu(np.column_stack([col(n) for n in names]))

    yaw = col("yaw")
    yaw_enu = math.pi / 2 - yaw  # NED yaw (clockwise from north) -> ENU (anticlockwise from east)
    return Trajectory(col("t"), enu(GROUPS[0]), enu(GROUPS[1]), enu(GROUPS[2]), yaw_enu,
                      -col("yaw_rate"))
