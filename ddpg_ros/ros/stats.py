"""Running statistics for the loop's diagnostics (no rclpy needed).

`Samples` keeps the most recent N values in a preallocated ring, so percentiles cost
nothing on the hot path (they are computed when diagnostics are published) and memory
stays bounded on runs of millions of steps; count and max cover the whole run.
"""

from __future__ import annotations

from collections import Counter

import numpy as np


class Samples:
    def __init__(self, capacity: int = 100_000):
        self._ring = np.zeros(capacity, dtype=np.float64)
        self._next = 0
        self.count = 0
        self.max = float("nan")

    def add(self, value: float) -> None:
        self._ring[self._next] = value
        self._next = (self._next + 1) % len(self._ring)
        self.count += 1
        if not value <= self.max:  # also true while max is still NaN
            self.max = value

    def values(self) -> np.ndarray:
        return self._ring[: min(self.count, len(self._ring))]

    def summary(self, scale: float = 1.0) -> dict[str, float]:
        """count, p50, p90, p99, p999, max (of the kept window; max of the whole run), times `scale`."""
        v = self.values()
        if len(v) == 0:
            return {"count": 0}
        p50, p90, p99, p999 = (float(x) * scale for x in np.percentile(v, [50, 90, 99, 99.9]))
        return {"count": self.count, "p50": p50, "p90": p90, "p99": p99, "p999": p999,
                "max": self.max * scale, "mean": float(v.mean()) * scale}


class ReasonCounter(Counter):
    """Counts of rejected or altered inputs by reason ("nan", "wrong_length", ...)."""

    def total(self) -> int:  # Counter.total exists from 3.10, kept explicit for readability
        return sum(self.values())
