"""Checks an incoming Action against the observation it claims to answer (no rclpy).

Every rejected or altered action gets a reason that is counted and logged; the physics is
only ever stepped with what `accept` returns, which is finite and inside the bounds.
"""

from __future__ import annotations

import numpy as np

# Reasons, as they appear in the counters and on /diagnostics.
LATE = "late"                  # answers the previous step, arrived after its deadline
STALE = "stale"                # answers an older step or another episode
UNKNOWN_STEP = "unknown_step"  # answers a step that was never published (another sim?)
STAMP_MISMATCH = "stamp_mismatch"  # right (episode, step), wrong stamp: not our observation
DUPLICATE = "duplicate"        # a second answer to the same step
WRONG_LENGTH = "wrong_length"
NON_FINITE = "non_finite"
CLAMPED = "clamped"            # accepted, but out of bounds and clamped into them
TERMINAL = "terminal"          # answers a terminal observation: nothing left to step


class ActionGate:
    def __init__(self, low: np.ndarray, high: np.ndarray):
        self.low = np.asarray(low, dtype=np.float64)
        self.high = np.asarray(high, dtype=np.float64)
        self.act_dim = len(self.low)

    def classify_target(self, answered: tuple[int, int, int], current: tuple[int, int, int],
                        previous: tuple[int, int, int] | None) -> str | None:
        """None when (episode, step, stamp_ns) `answered` is the current observation, else a reason."""
        if answered == current:
            return None
        if answered[:2] == current[:2]:
            return STAMP_MISMATCH
        if previous is not None and answered == previous:
            return LATE
        a_ep, a_step = answered[:2]
        c_ep, c_step = current[:2]
        if a_ep > c_ep or (a_ep == c_ep and a_step > c_step):
            return UNKNOWN_STEP
        return STALE

    def accept(self, values) -> tuple[np.ndarray | None, str | None]:
        """(action to apply or None, reason or None) for the raw action values of a message."""
        action = np.asarray(values, dtype=np.float64)
        if action.shape != (self.act_dim,):
            return None, WRONG_LENGTH
        if not np.all(np.isfinite(action)):
            return None, NON_FINITE
        clipped = np.clip(action, self.low, self.high)
        if not np.array_equal(clipped, action):
            return clipped, CLAMPED
        return action, None

    def zero(self) -> np.ndarray:
        """The 'zero' fallback: zero, moved into the bounds where zero lies outside them."""
        return np.clip(np.zeros(self.act_dim), self.low, self.high)
