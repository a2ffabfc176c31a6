"""Tracking metrics shared by the simulation, the service and the tlog analysis.

Nearest-point error (NPE): the distance from the vehicle to the closest point anywhere on the
reference path (not to the time-indexed reference point), computed against the path as a
polyline through dense samples: the nearest vertex is found with a k-d tree, then the two
segments beside it refine the distance, so the result does not depend on the sampling density
beyond its curvature.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


class PathDistance:
    """Distance from points to a polyline given by (N, 3) vertices."""

    def __init__(self, vertices: np.ndarray):
        v = np.asarray(vertices, float)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 1:
            raise ValueError(f"path vertices must be (N, 3), got {v.shape}")
        self.v = v
        self.tree = cKDTree(v)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        p = np.atleast_2d(np.asarray(points, float))
        _, idx = self.tree.query(p)
        best = np.linalg.norm(p - self.v[idx], axis=1)
        n = len(self.v)
        for lo_off in (-1, 0):
            a_i = np.clip(idx + lo_off, 0, n - 1)
            b_i = np.clip(idx + lo_off + 1, 0, n - 1)
            a, b = self.v[a_i], self.v[b_i]
            ab = b - a
            L2 = np.einsum("ij,ij->i", ab, ab)
            with np.errstate(invalid="ignore", divide="ignore"):
                s = np.where(L2 > 0, np.einsum("ij,ij->i", p - a, ab) / L2, 0.0)
            s = np.clip(s, 0.0, 1.0)
            d = np.linalg.norm(p - (a + s[:, None] * ab), axis=1)
            best = np.minimum(best, d)
        return best


def time_to_converge(t: np.ndarray, err: np.ndarray, threshold: float) -> float | None:
    """First time after which the error stays within ``threshold``; None if it never does."""
    above = np.nonzero(np.asarray(err) > threshold)[0]
    if len(above) == 0:
        return float(t[0])
    last = above[-1]
    if last + 1 >= len(t):
        return None
    return float(t[last + 1])


def rmse(a: np.ndarray, b: np.ndarray, axis: int = 0) -> np.ndarray:
    return np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2, axis=axis))


def percentile_summary(values, scale: float = 1.0) -> dict:
    """median / p99 / mean / max of a sample (None when empty)."""
    v = np.asarray(values, float) * scale
    if v.size == 0:
        return {"median": None, "p99": None, "mean": None, "max": None, "n": 0}
    return {"median": float(np.median(v)), "p99": float(np.percentile(v, 99)),
            "mean": float(np.mean(v)), "max": float(np.max(v)), "n": int(v.size)}
