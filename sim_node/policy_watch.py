"""When the policy stops answering and when it answers again, said in the log.

The counts in /diagnostics tell a dashboard that ticks are missed; a user watching the node's
output wants the moment it began and the moment it ended. One missed tick is not a policy gone
(a loaded machine misses 1 % of 100 Hz ticks one at a time): it is gone after GONE_AFTER misses
in a row, and the loop then says so once, again every REMIND_S while it stays gone, and once
when an answer applies again.
"""

from __future__ import annotations

GONE_AFTER = 3      # missed ticks in a row
REMIND_S = 10.0     # seconds between "still no answer" lines


class PolicyWatch:
    def __init__(self, log):
        """`log`: a logger (.warning, .info)."""
        self.log = log
        self.missed_in_a_row = 0
        self.first_miss = (0.0, 0, 0)  # (clock time, episode, step) of this run of misses
        self.reminded_at = 0.0

    @property
    def gone(self) -> bool:
        return self.missed_in_a_row >= GONE_AFTER

    def missed(self, now: float, episode: int, step: int, fallback: str) -> None:
        """A tick with no valid answer, at clock time `now`, on observation (episode, step),
        `fallback` (hold | zero) applying instead."""
        self.missed_in_a_row += 1
        if self.missed_in_a_row == 1:
            self.first_miss = (now, episode, step)
        if self.missed_in_a_row == GONE_AFTER:
            self.reminded_at = now
            self.log.warning(f"no answer from the policy for {GONE_AFTER} ticks in a row, since episode "
                             f"{self.first_miss[1]} step {self.first_miss[2]}: applying the '{fallback}' "
                             "fallback until it answers")
        elif self.gone and now - self.reminded_at >= REMIND_S:
            self.reminded_at = now
            self.log.warning(f"still no answer from the policy: {self.missed_in_a_row} ticks missed in "
                             f"{now - self.first_miss[0]:.1f} s")

    def answered(self, now: float) -> None:
        """A tick that applied the policy's answer."""
        if self.gone:
            self.log.info(f"the policy answers again, after {self.missed_in_a_row} missed ticks "
                          f"({now - self.first_miss[0]:.1f} s)")
        self.missed_in_a_row = 0
