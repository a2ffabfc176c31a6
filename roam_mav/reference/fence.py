"""The geofence: a box or an upright cylinder (world ENU, metres), and the clamp of a
reference onto it. A point outside is moved to the nearest point inside; its velocity and
acceleration components that point further out are dropped (so a feed-forward does not push
along the wall and out again)."""

from __future__ import annotations

import numpy as np

from ..paths import Path


class Fence:
    """``kind`` "box": ``lo``, ``hi`` (3,) ENU corners; "cylinder": ``center`` (2,) ENU,
    ``radius``, and ``lo[2]``, ``hi[2]`` the height range. "none": everything is inside."""

    def __init__(self, kind: str, lo=(-np.inf,) * 3, hi=(np.inf,) * 3, center=(0.0, 0.0),
                 radius: float = np.inf):
        if kind not in ("none", "box", "cylinder"):
            raise ValueError(f"fence kind {kind!r}")
        self.kind = kind
        self.lo = np.asarray(lo, float)
        self.hi = np.asarray(hi, float)
        self.center = np.asarray(center, float)
        self.radius = float(radius)

    def clamp(self, pos, vel=None, acc=None):
        """(N, 3) arrays -> (pos, vel, acc, outside (N,) bool), new arrays."""
        pos = np.array(pos, float, ndmin=2)
        vel = None if vel is None else np.array(vel, float, ndmin=2)
        acc = None if acc is None else np.array(acc, float, ndmin=2)
        out = np.zeros(len(pos), bool)
        if self.kind == "none":
            return pos, vel, acc, out
        lo, hi = self.lo.copy(), self.hi.copy()
        if self.kind == "cylinder":
            lo[:2], hi[:2] = -np.inf, np.inf
        for c in range(3):
            low, high = pos[:, c] < lo[c], pos[:, c] > hi[c]
            out |= low | high
            pos[low, c] = lo[c]
            pos[high, c] = hi[c]
            for w in (vel, acc):
                if w is not None:
                    w[low & (w[:, c] < 0), c] = 0.0
                    w[high & (w[:, c] > 0), c] = 0.0
        if self.kind == "cylinder":
            d = pos[:, :2] - self.center
            r = np.linalg.norm(d, axis=1)
            far = r > self.radius
            if np.any(far):
                out |= far
                n = d[far] / r[far, None]
                pos[far, :2] = self.center + n * self.radius
                for w in (vel, acc):
                    if w is not None:
                        radial = np.sum(w[far, :2] * n, axis=1)
                        w[far, :2] -= np.maximum(radial, 0.0)[:, None] * n
        return pos, vel, acc, out

    def contains(self, pos) -> np.ndarray:
        return ~self.clamp(pos)[3]


class FencedPath(Path):
    """``inner`` clamped onto ``fence``; ``clamped`` counts the evaluated times outside."""

    def __init__(self, inner: Path, fence: Fence):
        self.inner = inner
        self.fence = fence
        self.yaw = inner.yaw
        self.clamped = 0

    def eval(self, t):
        pos, vel, acc, yaw = self.inner.eval(t)
        if self.fence.kind == "none":
            return pos, vel, acc, yaw
        pos, vel, acc, out = self.fence.clamp(pos, vel, acc)
        self.clamped += int(np.count_nonzero(out))
        return pos, vel, acc, yaw
