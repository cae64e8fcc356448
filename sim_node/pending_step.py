"""The step sim_node's loop waits on (no rclpy): the observation it published last and the
valid action that arrived for it.

Each incoming action is checked by the action gate against the observation it claims to
answer; a ros2_control command has no stamp, so the newest one answers. Plain values in
(what was answered, the action values, when they arrived), so tests need no messages.
"""

from __future__ import annotations

import numpy as np

from ddpg_ros.ros.reason_log import ReasonLog
from sim_node import action_gate
from sim_node.action_gate import ActionGate
from sim_node.statistics import LoopStatistics

Key = tuple[int, int, int]  # (episode, step, stamp_ns) of an observation


class PendingStep:
    """The observation out last (and the one before, so an answer to it counts as late, not
    stale), whether it ends the episode, and the valid action for it: an Action's first, a
    command's newest. What it turns away is counted in the loop's statistics."""

    def __init__(self, gate: ActionGate, stats: LoopStatistics, log):
        self.gate = gate
        self.stats = stats
        self.log = log                 # a logger: .warning(text)
        self.reject_log = ReasonLog()
        self.current: Key | None = None  # published last
        self.previous: Key | None = None
        self.published_at = 0.0          # monotonic time the current observation went out
        self.previous_published_at = 0.0
        self.episode_over = False        # the current observation is terminal or truncated
        self.answer: np.ndarray | None = None  # the valid answer to it, once one came

    def expect(self, key: Key, episode_over: bool, published_at: float) -> None:
        """A new observation goes out: answers to it are valid from now on."""
        self.previous, self.previous_published_at = self.current, self.published_at
        self.current = key
        self.answer = None
        self.episode_over = episode_over
        self.published_at = published_at

    def on_action(self, answered: Key, values, received: float) -> None:
        """An Action answering observation `answered`, with `values`, taken at monotonic `received`."""
        if self.current is None:
            return
        reason = self.gate.classify_target(answered, self.current, self.previous)
        if reason == action_gate.LATE:
            self.stats.latency.add(received - self.previous_published_at)
        if reason is None:
            if self.answer is not None:
                reason = action_gate.DUPLICATE
            elif self.episode_over:
                # Nothing to step: the next tick resets. Not an error, but counted.
                reason = action_gate.TERMINAL
        if reason is None:
            action, reason = self.gate.accept(values)
            if action is not None:
                self.stats.latency.add(received - self.published_at)
                self.answer = action
        if reason is not None:
            self._reject(reason, received, lambda: f"action for episode {answered[0]} step {answered[1]} "
                                                   f"({len(values)} values)")

    def on_command(self, values, received: float) -> None:
        """ros2_control: the newest command is applied at the next tick, as hardware takes it; it has
        no stamp, so the latency is from the joint_states last published to its first command."""
        if self.current is None:
            return
        if self.episode_over:
            self._reject(action_gate.TERMINAL, received, str)
            return
        action, reason = self.gate.accept(values)
        if action is not None:
            if self.answer is None:
                self.stats.latency.add(received - self.published_at)
            self.answer = action
        if reason is not None:
            self._reject(reason, received, lambda: f"command ({len(values)} values)")

    def _reject(self, reason: str, received: float, describe) -> None:
        """Count a rejected (or clamped) answer; log it when its reason is due (ReasonLog)."""
        self.stats.rejected[reason] += 1
        if reason == action_gate.TERMINAL:
            return
        more = self.reject_log.due(reason, received)
        if more is not None:
            self.log.warning(f"{describe()}: {reason} (current: episode {self.current[0]} step "
                             f"{self.current[1]}){ReasonLog.since(more)}")
