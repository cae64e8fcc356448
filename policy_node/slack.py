"""What policy_node does in slack time with lean_wait (no rclpy): right after an answer went out,
or when nothing came for a housekeeping period, the next input being a period away.

Each item runs only when due: the executor's ready work (services, parameters, lifecycle
transitions, actor_topic), the checkpoint poll, /diagnostics, and garbage collection
(ddpg_ros.ros.lean.GcControl). The periods are parameters that are not live, so they are read once.
"""

from __future__ import annotations

from typing import Callable

from policy_node.actor_keeper import ActorKeeper
from policy_node.parameters import PolicyParameters


class SlackWork:
    """`executor` serves the node; `gc_control` is a started GcControl; `now` is monotonic."""

    def __init__(self, params: PolicyParameters, executor, actors: ActorKeeper,
                 publish_diagnostics: Callable[[], None], gc_control, now: float):
        self.params, self.executor, self.actors = params, executor, actors
        self.publish_diagnostics, self.gc_control = publish_diagnostics, gc_control
        self.housekeeping_due = now
        self.watch_due = now + params.watch_period
        self.diagnostics_due = now + params.diagnostics_period

    def run(self, now: float) -> None:
        """The items due at monotonic `now`."""
        params = self.params
        if now >= self.housekeeping_due:
            self.executor.spin_once(timeout_sec=0.0)  # services, parameters
            self.housekeeping_due = now + params.housekeeping_period
        if params.watch_checkpoint and now >= self.watch_due:
            self.actors.poll_checkpoint()
            self.watch_due = now + params.watch_period
        if now >= self.diagnostics_due:
            self.publish_diagnostics()
            self.diagnostics_due = now + params.diagnostics_period
        self.gc_control.slack(now)
