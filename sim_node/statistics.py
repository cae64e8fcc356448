"""What sim_node's loop counts, in one place (no rclpy): the answer checks, the schedule and
the ticks all add to one `LoopStatistics`, and /diagnostics, the stats file and the last log
line read it."""

from __future__ import annotations

from collections import Counter

from ddpg_ros.ros.stats import Samples


class LoopStatistics:
    def __init__(self, window: int):
        self.latency = Samples(window)        # seconds from an observation out to its answer in
        self.tick_lateness = Samples(window)  # realtime: seconds a tick started after its time
        # Where a tick's own time goes (the rest of the round trip is transport and policy_node):
        self.physics = Samples(window)        # seconds in env.step
        self.publish = Samples(window)        # seconds composing and publishing an observation
        self.ticks = 0
        self.misses = 0    # ticks with no valid answer: the fallback applied
        self.dropped = 0   # drop_rate's: valid answers not applied
        self.overruns = 0  # realtime: ticks that ran past the next one
        self.rejected: Counter[str] = Counter()  # answers by action_gate reason
        self.non_finite_observations = 0
        self.episode_returns: list[float] = []   # of every episode that ended

    def counts(self) -> dict:
        """The counters and summaries as the stats file names them."""
        return {
            "deadline_misses": self.misses, "dropped": self.dropped, "overruns": self.overruns,
            "rejected": dict(self.rejected), "non_finite_observations": self.non_finite_observations,
            "latency_ms": self.latency.summary(1e3), "tick_lateness_ms": self.tick_lateness.summary(1e3),
            "physics_us": self.physics.summary(1e6), "publish_us": self.publish.summary(1e6),
            "episode_returns": self.episode_returns[-100:],
        }
