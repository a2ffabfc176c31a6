"""Reference paths and the full-state reference the MPC tracks.

Each path gives position, velocity and acceleration (world ENU) and yaw as functions of time,
vectorized over a time array. :func:`full_state_reference` turns them into the 12-state
reference [pos, vel, 0 rates, roll/pitch for the path's acceleration, yaw].
"""

from __future__ import annotations

import math

import numpy as np

from .config import ReferenceConfig


class Path:
    """A time-parametrized path. ``eval(t)`` returns pos (N,3), vel (N,3), acc (N,3), yaw (N,)."""

    yaw: float = 0.0

    def eval(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        raise NotImplementedError

    def sample(self, duration_s: float, resolution_s: float) -> np.ndarray:
        """Dense (N,3) samples of the path over [0, duration] for the nearest-point error."""
        n = max(2, int(math.ceil(duration_s / resolution_s)) + 1)
        return self.eval(np.linspace(0.0, duration_s, n))[0]


class PaperPath(Path):
    """x = ax sin(wx t), y = ay cos(wy t), z = vz t, fixed yaw (Section V)."""

    def __init__(self, amp=(1.0, 1.0), omega=(0.035, 0.045), climb=0.2, yaw=math.pi / 4):
        self.ax, self.ay = amp
        self.wx, self.wy = omega
        self.vz = climb
        self.yaw = yaw

    def eval(self, t):
        t = np.asarray(t, float)
        sx, cx = np.sin(self.wx * t), np.cos(self.wx * t)
        sy, cy = np.sin(self.wy * t), np.cos(self.wy * t)
        z0 = np.zeros_like(t)
        pos = np.stack([self.ax * sx, self.ay * cy, self.vz * t], axis=-1)
        vel = np.stack([self.ax * self.wx * cx, -self.ay * self.wy * sy, z0 + self.vz], axis=-1)
        acc = np.stack([-self.ax * self.wx**2 * sx, -self.ay * self.wy**2 * cy, z0], axis=-1)
        return pos, vel, acc, z0 + self.yaw


class HoverPath(Path):
    def __init__(self, center=(0.0, 0.0, 1.0), yaw=0.0):
        self.center = np.asarray(center, float)
        self.yaw = yaw

    def eval(self, t):
        t = np.asarray(t, float)
        z = np.zeros(t.shape + (3,))
        return z + self.center, z.copy(), z.copy(), np.zeros_like(t) + self.yaw


class Figure8Path(Path):
    """Lemniscate of Gerono in the horizontal plane: x = rx sin(w t), y = ry sin(2 w t) / 2... centred."""

    def __init__(self, center=(0.0, 0.0, 1.0), radius=(1.0, 0.5), period_s=12.0, yaw=0.0):
        self.center = np.asarray(center, float)
        self.rx, self.ry = radius
        self.w = 2.0 * math.pi / period_s
        self.yaw = yaw

    def eval(self, t):
        t = np.asarray(t, float)
        w = self.w
        z0 = np.zeros_like(t)
        pos = np.stack([self.rx * np.sin(w * t), self.ry * np.sin(2 * w * t), z0], axis=-1) + self.center
        vel = np.stack([self.rx * w * np.cos(w * t), 2 * self.ry * w * np.cos(2 * w * t), z0], axis=-1)
        acc = np.stack([-self.rx * w**2 * np.sin(w * t), -4 * self.ry * w**2 * np.sin(2 * w * t), z0],
                       axis=-1)
        return pos, vel, acc, z0 + self.yaw


def make_path(cfg: ReferenceConfig) -> Path:
    yaw = math.radians(cfg.yaw_deg)
    if cfg.kind == "paper":
        return PaperPath(cfg.paper_amp_m, cfg.paper_omega_rad_s, cfg.paper_climb_m_s, yaw)
    if cfg.kind == "hover":
        return HoverPath(cfg.center_m, yaw)
    if cfg.kind == "figure8":
        return Figure8Path(cfg.center_m, cfg.fig8_radius_m, cfg.fig8_period_s, yaw)
    raise ValueError(f"reference.kind: unknown path {cfg.kind!r}")


class OffsetPath(Path):
    """A path translated so that it starts at ``anchor`` (the service engages anywhere)."""

    def __init__(self, inner: Path, anchor):
        self.inner = inner
        self.yaw = inner.yaw
        self.offset = np.asarray(anchor, float) - inner.eval(np.array([0.0]))[0][0]

    def eval(self, t):
        pos, vel, acc, yaw = self.inner.eval(np.asarray(t, float))
        return pos + self.offset, vel, acc, yaw


def full_state_reference(path: Path, t: np.ndarray, g: float) -> np.ndarray:
    """(N, 12) reference states at times t: position, velocity, the small-angle roll and pitch
    that produce the path's horizontal acceleration at its yaw, zero body rates, yaw."""
    pos, vel, acc, yaw = path.eval(t)
    ref = np.zeros((len(np.atleast_1d(t)), 12))
    ref[:, 0:3] = pos
    ref[:, 3:6] = vel
    c, s = np.cos(yaw), np.sin(yaw)
    # linearized Eq. (3): ax = g (c theta + s phi), ay = g (s theta - c phi)
    ref[:, 10] = (c * acc[:, 0] + s * acc[:, 1]) / g
    ref[:, 9] = (s * acc[:, 0] - c * acc[:, 1]) / g
    ref[:, 11] = yaw
    return ref


def acceleration_of_attitude(roll: float, pitch: float, yaw: float, g: float) -> np.ndarray:
    """The horizontal acceleration (3,) world ENU that a hovering thrust at this roll and pitch
    gives: the inverse of :func:`full_state_reference`'s roll and pitch (linearized Eq. (3))."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([g * (c * pitch + s * roll), g * (s * pitch - c * roll), 0.0])
