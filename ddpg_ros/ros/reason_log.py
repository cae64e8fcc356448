"""One log line a second per reason, decided before any formatting: a flood of bad input
must cost a control loop a counter increment each, not a log call. (rclpy's
throttle_duration_sec is per call site: one bad input would hide the next, different one.)"""

from __future__ import annotations

from collections import Counter


class ReasonLog:
    def __init__(self, period_s: float = 1.0):
        self.period_s = period_s
        self._next_at: dict[str, float] = {}  # per reason: when the next line may be logged
        self._unlogged: Counter[str] = Counter()

    def due(self, reason: str, now: float) -> int | None:
        """None while `reason`'s next line must wait; else how many more of it went unlogged since its last line."""
        self._unlogged[reason] += 1
        if now < self._next_at.get(reason, 0.0):
            return None
        self._next_at[reason] = now + self.period_s
        more = self._unlogged[reason] - 1
        self._unlogged[reason] = 0
        return more

    @staticmethod
    def since(more: int) -> str:
        return f"; {more} more rejected since the last report" if more > 0 else ""
