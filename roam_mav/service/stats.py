"""Fixed-size statistics for a service that runs for hours: memory does not grow with time.

:class:`Quantiles` is a histogram with logarithmic bins (``per_decade`` bins per factor of 10,
from ``lo`` to ``hi``), so its median and p99 are within one bin (1.2 % at 200 per decade) of
the exact order statistics, whatever the number of samples; the last ``recent`` samples are
also kept for the status line's window.
"""

from __future__ import annotations

import math
from collections import deque


class Quantiles:
    def __init__(self, lo: float = 0.1, hi: float = 1e8, per_decade: int = 200, recent: int = 500):
        self.lo = lo
        self.k = per_decade / math.log(10.0)
        self.nbins = int(math.ceil(math.log(hi / lo) * self.k)) + 1
        self.counts = [0] * self.nbins
        self.n = 0
        self.max = -math.inf
        self.min = math.inf
        self.recent: deque = deque(maxlen=recent)

    def add(self, v: float) -> None:
        self.n += 1
        if v > self.max:
            self.max = v
        if v < self.min:
            self.min = v
        self.recent.append(v)
        i = int(math.log(v / self.lo) * self.k) if v > self.lo else 0
        self.counts[min(i, self.nbins - 1)] += 1

    def quantile(self, q: float) -> float | None:
        """The q-quantile (0..1): the geometric centre of the bin holding it, clamped to the
        observed range; None without samples."""
        if not self.n:
            return None
        target = q * (self.n - 1)
        acc = 0
        for i, c in enumerate(self.counts):
            acc += c
            if acc > target:
                v = self.lo * math.exp((i + 0.5) / self.k)
                return min(max(v, self.min), self.max)
        return self.max

    def summary(self) -> dict | None:
        if not self.n:
            return None
        return {"median": self.quantile(0.5), "p99": self.quantile(0.99), "max": self.max,
                "n": self.n}
