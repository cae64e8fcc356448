"""Running statistics for the loop's diagnostics, and the one percentile summary every
figure of the project uses (no rclpy needed).

`Samples` keeps the most recent N values in a preallocated ring, so percentiles cost
nothing on the hot path (they are computed when diagnostics are published) and memory
stays bounded on runs of millions of steps; count and max cover the whole run.
"""

from __future__ import annotations

import numpy as np

PERCENTILES = {"p50": 50.0, "p90": 90.0, "p99": 99.0, "p999": 99.9}
SUMMARY_KEYS = (*PERCENTILES, "max", "mean")


def summarize(values, scale: float = 1.0) -> dict[str, float]:
    """count, p50, p90, p99, p999, max and mean of `values`, times `scale`; only the count when empty."""
    v = np.asarray(values, dtype=np.float64)
    if len(v) == 0:
        return {"count": 0}
    quantiles = np.percentile(v, list(PERCENTILES.values())) * scale
    return {"count": len(v), **{k: float(q) for k, q in zip(PERCENTILES, quantiles)},
            "max": float(v.max()) * scale, "mean": float(v.mean()) * scale}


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
        """`summarize` of the kept window, with the count and max of the whole run."""
        out = summarize(self.values(), scale)
        if self.count:
            out.update(count=self.count, max=self.max * scale)
        return out
