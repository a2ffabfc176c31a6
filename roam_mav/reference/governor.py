"""The reference governor: what the MPC is asked to track, made flyable.

A source (the mission's path, a streamed position target) says where the vehicle should be;
it may start somewhere else than the vehicle is, move faster than it can, or jump. The
governor is a third-order filter between the source and the MPC: it starts from the vehicle's
measured position and velocity (at the engagement, and at every jump of the source) and
reaches the source's reference with its speed, acceleration and jerk within the configured
limits; once on the source it follows it exactly (the source's velocity and acceleration are
fed forward).

One step of period dt, per 3-vector (world ENU), with target (pr, vr, ar) from the source:

    e  = pr - p;  vc = vr + e/|e| min(kp |e|, vb(|e|)),  |vc| <= v_max
    ev = vc - v;  ac = ar + ev/|ev| min(kv |ev|, sqrt(2 (j_max/2) |ev|)),  |ac| <= a_max
    j  = jr + ka (ac - a),  |j| <= j_max,  |a + j dt| <= a_max   (jr: the source's jerk)

and p, v, a integrated exactly for the constant j over dt,

with kp = w/3, kv = w, ka = 3 w (a triple pole at -w in the linear region: no overshoot), and
braking laws with half the limits so that a large step arrives without overshoot: vb(d) the
speed from which a stop within d takes v^2 / (2 a) + v a / (2 j) (the acceleration ramped at
the jerk limit), with a = a_max / 2, j = j_max / 2. Steps from 5 cm to 20 m overshoot by at
most 0.4 % for bandwidths up to 3 rad/s and j_max >= 2 a_max (what the service's config
allows; tests/test_governor.py). |a| <= a_max and |j| <= j_max hold by construction (the new acceleration is
projected onto the limit's ball); the speed is held at v_max by the velocity loop (within 1 % in
tests/test_governor.py). The yaw slews towards the source's at no more than yaw_rate_max.

:class:`GovernedPath` is a :class:`roam_mav.paths.Path`: the filter rolled out on the
control grid from its start, lazily and deterministically (``eval`` at any time: the rows on
the grid, Taylor-expanded in between, exact for the piecewise constant jerk), so that the
controller's horizon reference is the governor's own prediction; a new source (a new stream
sample) gives a new GovernedPath that starts from the old one's state (or from the measured
state, at a jump).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..kernels import _jit
from ..paths import Path

# row layout of the rollout: p (3), v (3), a (3), yaw, then the jerk (3) and yaw rate applied
# over the period that starts at the row's time
P0, V0, A0, YAW, J0, YR, NCOL = 0, 3, 6, 9, 10, 13, 14


@dataclass(frozen=True)
class GovernorLimits:
    speed_m_s: float = 2.0
    accel_m_s2: float = 2.5
    jerk_m_s3: float = 8.0
    yaw_rate_rad_s: float = 0.4
    bandwidth_rad_s: float = 3.0

    def array(self) -> np.ndarray:
        w = self.bandwidth_rad_s
        return np.array([self.speed_m_s, self.accel_m_s2, self.jerk_m_s3, self.yaw_rate_rad_s,
                         w / 3.0, w, 3.0 * w])


@_jit
def _norm3(x, y, z):
    return math.sqrt(x * x + y * y + z * z)


@_jit
def _limit3(x, y, z, lim):
    """(x, y, z) scaled down onto the ball of radius ``lim`` when outside it."""
    nv = _norm3(x, y, z)
    if nv > lim:
        f = lim / nv
        return x * f, y * f, z * f
    return x, y, z


@_jit
def govern(src, buf, k0, n, lim, dt):
    """Fill rows k0 + 1 .. k0 + n of ``buf`` (NCOL columns) from row k0 and the source
    ``src`` (n + 1, 10: p, v, a, yaw at the times of rows k0 ... k0 + n); also writes the jerk
    and yaw rate of rows k0 .. k0 + n - 1. The feedback compares each row with the source at
    its own time; the source's jerk (its acceleration's change over the period) is fed
    forward, so that a row on the source stays on it."""
    vmax, amax, jmax, yrmax, kp, kv, ka = lim[0], lim[1], lim[2], lim[3], lim[4], lim[5], lim[6]
    abrk = 0.5 * amax
    jbrk = 0.5 * jmax
    for i in range(n):
        r = buf[k0 + i]
        s = src[i]
        s1 = src[i + 1]
        # velocity command
        ex, ey, ez = s[0] - r[0], s[1] - r[1], s[2] - r[2]
        ne = _norm3(ex, ey, ez)
        vcx, vcy, vcz = s[3], s[4], s[5]
        if ne > 1e-12:
            # the speed from which it stops within ne: v^2 / (2 a) + v a / (2 j) = ne
            c = abrk * abrk / (2.0 * jbrk)
            vb = -c + math.sqrt(c * c + 2.0 * abrk * ne)
            g = min(kp * ne, vb) / ne
            vcx += g * ex
            vcy += g * ey
            vcz += g * ez
        vcx, vcy, vcz = _limit3(vcx, vcy, vcz, vmax)
        # acceleration command
        ex, ey, ez = vcx - r[3], vcy - r[4], vcz - r[5]
        ne = _norm3(ex, ey, ez)
        acx, acy, acz = s[6], s[7], s[8]
        if ne > 1e-12:
            g = min(kv * ne, math.sqrt(2.0 * jbrk * ne)) / ne
            acx += g * ex
            acy += g * ey
            acz += g * ez
        acx, acy, acz = _limit3(acx, acy, acz, amax)
        # jerk
        jx = (s1[6] - s[6]) / dt + ka * (acx - r[6])
        jy = (s1[7] - s[7]) / dt + ka * (acy - r[7])
        jz = (s1[8] - s[8]) / dt + ka * (acz - r[8])
        jx, jy, jz = _limit3(jx, jy, jz, jmax)
        # the new acceleration projected onto the limit's ball (the jerk feed-forward of a
        # source beyond the limits must not take it out; a projection onto a convex set that
        # holds the old acceleration moves it no further: the jerk stays within its limit)
        nx, ny, nz = r[6] + jx * dt, r[7] + jy * dt, r[8] + jz * dt
        nn = _norm3(nx, ny, nz)
        if nn > amax and nn > _norm3(r[6], r[7], r[8]):
            f = max(amax, _norm3(r[6], r[7], r[8])) / nn
            jx = (nx * f - r[6]) / dt
            jy = (ny * f - r[7]) / dt
            jz = (nz * f - r[8]) / dt
        # yaw: towards the source's, on the nearest branch, rate-limited
        dy = (s1[9] - r[9] + math.pi) % (2.0 * math.pi) - math.pi
        yr = dy / dt
        if yr > yrmax:
            yr = yrmax
        elif yr < -yrmax:
            yr = -yrmax
        r[10], r[11], r[12], r[13] = jx, jy, jz, yr
        q = buf[k0 + i + 1]
        d2 = dt * dt / 2.0
        d3 = dt * dt * dt / 6.0
        for c, jc in ((0, jx), (1, jy), (2, jz)):
            p, v, a = r[c], r[3 + c], r[6 + c]
            q[c] = p + v * dt + a * d2 + jc * d3
            q[3 + c] = v + a * dt + jc * d2
            q[6 + c] = a + jc * dt
        q[9] = r[9] + yr * dt
        q[10], q[11], q[12], q[13] = 0.0, 0.0, 0.0, 0.0


class GovernedPath(Path):
    """``source`` as the governor flies it from (t0, pos, vel, acc, yaw) (world ENU; times in
    the source's own time). Rows on the grid t0 + k dt are computed on demand, in chunks, and
    rows more than ``KEEP`` periods before the earliest time asked for lately are dropped (the
    service runs for hours)."""

    CHUNK = 128
    KEEP = 256

    def __init__(self, source: Path, limits: GovernorLimits, t0: float, pos, vel, acc=None,
                 yaw: float | None = None, dt: float = 0.02):
        self.source = source
        self.limits = limits
        self._lim = limits.array()
        self.t0 = float(t0)
        self.dt = float(dt)
        row = np.zeros(NCOL)
        row[P0:P0 + 3] = pos
        row[V0:V0 + 3] = vel
        if acc is not None:
            row[A0:A0 + 3] = acc
        src_yaw = float(source.eval(np.array([self.t0]))[3][0])
        row[YAW] = src_yaw if yaw is None else float(yaw)
        if not np.all(np.isfinite(row)):
            raise ValueError(f"governor start not finite: {row[:10]}")
        self.yaw = source.yaw
        self._buf = np.zeros((self.CHUNK + 1, NCOL))
        self._buf[0] = row
        self._base = 0   # grid index of buffer row 0
        self._n = 1      # rows filled

    def _extend(self, k_last: int) -> None:
        """Rows up to grid index ``k_last`` (at least)."""
        need = k_last - (self._base + self._n - 1)
        if need <= 0:
            return
        n = max(need, self.CHUNK)
        if self._n + n > len(self._buf):
            keep_from = max(0, min(self._n - 1, self._lowest - self._base - self.KEEP))
            rows = self._buf[keep_from:self._n]
            buf = np.zeros((len(rows) + n + self.CHUNK, NCOL))
            buf[:len(rows)] = rows
            self._buf, self._base, self._n = buf, self._base + keep_from, len(rows)
        k_first = self._base + self._n  # grid index of the first new row
        times = self.t0 + self.dt * np.arange(k_first - 1, k_first + n)
        pos, vel, acc, yaw = self.source.eval(times)
        src = np.empty((n + 1, 10))
        src[:, 0:3], src[:, 3:6], src[:, 6:9], src[:, 9] = pos, vel, acc, yaw
        if not np.all(np.isfinite(src)):
            raise ValueError("the governor's source is not finite")
        govern(src, self._buf, self._n - 1, n, self._lim, self.dt)
        self._n += n

    _lowest = 0

    def rows(self, t):
        """Grid row of each time and the time since it (s); before t0: row 0."""
        t = np.atleast_1d(np.asarray(t, float))
        tau = np.maximum(t - self.t0, 0.0)
        k = np.floor(tau / self.dt + 1e-9).astype(np.int64)
        kmin = int(k.min())
        self._lowest = kmin
        self._extend(int(k.max()) + 1)
        if kmin < self._base:  # older than what is kept: the oldest row kept
            k = np.maximum(k, self._base)
        f = tau - k * self.dt
        return self._buf[k - self._base], np.maximum(f, 0.0)

    def eval(self, t):
        R, f = self.rows(t)
        f1 = f[:, None]
        j = R[:, J0:J0 + 3]
        a = R[:, A0:A0 + 3]
        v = R[:, V0:V0 + 3]
        pos = R[:, P0:P0 + 3] + v * f1 + a * f1 ** 2 / 2 + j * f1 ** 3 / 6
        vel = v + a * f1 + j * f1 ** 2 / 2
        acc = a + j * f1
        yaw = R[:, YAW] + R[:, YR] * f
        return pos, vel, acc, yaw

    def state_at(self, t: float):
        """(pos, vel, acc, yaw) at time t: where a successor starts."""
        pos, vel, acc, yaw = self.eval(np.array([float(t)]))
        return pos[0], vel[0], acc[0], float(yaw[0])

    def jerk_at(self, t) -> np.ndarray:
        return self.rows(t)[0][:, J0:J0 + 3]


def warm_up() -> None:
    """Compile (or load from the cache) the rollout kernel before a step in flight needs it."""
    buf = np.zeros((2, NCOL))
    govern(np.zeros((2, 10)), buf, 0, 1, GovernorLimits().array(), 0.02)
