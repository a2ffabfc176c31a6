"""External disturbance models on the six acceleration channels (m/s^2 world, rad/s^2 body).

d(t) = A sin(2 pi f t + phase) + N(0, sigma^2) (the paper's, Section V) + constant + step gust.
The Gaussian part is drawn from a seeded generator once per ``noise_hold_s`` and held in
between, so a given seed gives the same disturbance whatever the integration step.

The noise is one stream of standard normals per seed, row k (6 values) held over
[k hold, (k + 1) hold). It is drawn in chunks of ``NOISE_CHUNK_ROWS`` rows from one generator as
time advances and only the last ``NOISE_WINDOW_CHUNKS`` chunks are kept, so a sample costs O(1)
(amortized) and the memory is bounded however long the run; numpy's Generator draws sequentially,
so the chunks are bit-identical to one large ``standard_normal((n, 6))`` draw. A query older than
the window (no caller in this project does that: the simulations move forward) redraws the stream
from the seed up to it, which is correct but costs O(k) once.
"""

from __future__ import annotations

import numpy as np

from .config import DisturbanceConfig

NOISE_CHUNK_ROWS = 1024    # rows (of 6 standard normals) per draw: 20.48 s at the 0.02 s hold
NOISE_WINDOW_CHUNKS = 2    # chunks kept: the current one and the one before it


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
        self._has_noise = bool(np.any(self._sigma > 0))
        self._rng = np.random.default_rng(seed)
        self._next_chunk = 0   # index of the chunk the generator draws next
        self._chunks: dict[int, np.ndarray] = {}  # the last NOISE_WINDOW_CHUNKS chunks drawn
        self.noise_rows_drawn = 0  # rows drawn since construction (redraws included)

    @property
    def noise_rows_held(self) -> int:
        """Rows of noise in memory (bounded by NOISE_WINDOW_CHUNKS * NOISE_CHUNK_ROWS)."""
        return sum(len(c) for c in self._chunks.values())

    def _chunk(self, c: int) -> np.ndarray:
        rows = self._chunks.get(c)
        if rows is not None:
            return rows
        if c < self._next_chunk:  # older than the window: redraw the stream from the seed
            self._rng = np.random.default_rng(self._seed)
            self._next_chunk = 0
            self._chunks.clear()
        while self._next_chunk <= c:
            rows = self._rng.standard_normal((NOISE_CHUNK_ROWS, 6))
            self.noise_rows_drawn += NOISE_CHUNK_ROWS
            self._chunks[self._next_chunk] = rows
            self._next_chunk += 1
            if len(self._chunks) > NOISE_WINDOW_CHUNKS:
                del self._chunks[min(self._chunks)]
        return rows

    def _noise_at(self, t: float) -> np.ndarray:
        k = int(np.floor(t / self.cfg.noise_hold_s + 1e-9))
        if k < 0:
            return np.zeros(6)
        c, i = divmod(k, NOISE_CHUNK_ROWS)
        return self._chunk(c)[i] * self._sigma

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
