"""When a rejected input is logged: decided per reason before any formatting, so that a flood of
bad input costs a control loop a counter increment each, not a log call. (rclpy's
throttle_duration_sec is per call site: one bad input would hide the next, different one.)

A reason's first line comes at once; while it goes on, the gap to its next line doubles from
one second to a minute, so a fault that lasts (a sim whose env differs from the actor's: every
observation refused) is said once with its reason and then reminded of, not logged every second
for as long as it runs (issue 35: an ERROR a second, forever). A reason quiet for a minute starts
again at one second: its return is news.
"""

from __future__ import annotations

from collections import Counter

FIRST_GAP_S = 1.0
LONGEST_GAP_S = 60.0


class ReasonLog:
    def __init__(self, first_gap_s: float = FIRST_GAP_S, longest_gap_s: float = LONGEST_GAP_S):
        self.first_gap_s, self.longest_gap_s = first_gap_s, longest_gap_s
        self._next_at: dict[str, float] = {}  # per reason: when the next line may be logged
        self._gap: dict[str, float] = {}      # per reason: the wait after its next line
        self._last_seen: dict[str, float] = {}
        self._unlogged: Counter[str] = Counter()

    def due(self, reason: str, now: float) -> int | None:
        """None while `reason`'s next line must wait; else how many more of it went unlogged since its last line."""
        self._unlogged[reason] += 1
        last_seen, self._last_seen[reason] = self._last_seen.get(reason), now
        if last_seen is None or now - last_seen > self.longest_gap_s:
            self._gap[reason] = self.first_gap_s
        if now < self._next_at.get(reason, 0.0):
            return None
        gap = self._gap[reason]
        self._next_at[reason] = now + gap
        self._gap[reason] = min(2 * gap, self.longest_gap_s)
        more = self._unlogged[reason] - 1
        self._unlogged[reason] = 0
        return more

    @staticmethod
    def since(more: int) -> str:
        return f"; {more} more rejected since the last report" if more > 0 else ""
