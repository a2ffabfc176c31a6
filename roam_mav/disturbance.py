"""External disturbance models on the six acceleration channels (m/s^2 world, rad/s^2 body).

d(t) = A sin(2 pi f t + phase) + N(0, sigma^2) (the paper's, Section V) + constant + step gust.
The Gaussian part is drawn from a seeded generator once per ``noise_hold_s`` and held in
between, so a given seed gives the same disturbance whatever the integration step.
"""

from __future__ import annotations

import numpy as np

from .config import DisturbanceConfig


class Disturbance:
    """Callable d(t) -> (6,) array. Deterministic for a given seed; query in any time order."""

    def __init__(self, cfg: DisturbanceConfig, seed: int = 0):
        self.cfg = cfg
        self._amp = np.asarray(cfg.amplitude, float)
        self._w = 2.0 * np.pi * np.asarray(cfg.frequency_hz, float)
        self._phase = np.asarray(cfg.phase_rad, float)
        self._sigma = np.asarray(cfg.noise_std, float)
        self._const = np.asarray(cfg.constant, float)
        self._gust = np.asarray(cfg.gust, float)
        self._seed = seed
        self._noise = np.zeros((0, 6))
        self._has_noise = bool(np.any(self._sigma > 0))

    def _noise_at(self, t: float) -> np.ndarray:
        k = int(np.floor(t / self.cfg.noise_hold_s + 1e-9))
        if k < 0:
            return np.zeros(6)
        if k >= len(self._noise):
            n = max(2 * len(self._noise), k + 1, 1024)
            # one stream of standard normals per seed, extended deterministically
            rng = np.random.default_rng(self._seed)
            self._noise = rng.standard_normal((n, 6))
        return self._noise[k] * self._sigma

    def __call__(self, t: float) -> np.ndarray:
        d = self._amp * np.sin(self._w * t + self._phase) + self._const
        if self._has_noise:
            d = d + self._noise_at(t)
        c = self.cfg
        if c.gust_duration_s > 0 and c.gust_start_s <= t < c.gust_start_s + c.gust_duration_s:
            d = d + self._gust
        return d

    def rms(self, duration_s: float, dt: float = 0.02, skip_s: float = 0.0) -> np.ndarray:
        ts = np.arange(skip_s, duration_s, dt)
        vals = np.array([self(t) for t in ts]) if len(ts) else np.zeros((1, 6))
        return np.sqrt(np.mean(vals**2, axis=0))
