"""What sim_node's loop counts, in one place (no rclpy): the answer checks, the schedule and
the ticks all add to one `LoopStatistics`, and /diagnostics, the stats file and the last log
line read it."""

from __future__ import annotations

from collections import Counter, deque

from ddpg_ros.randomization import NOMINAL, element_names
from ddpg_ros.ros.stats import Samples

KEPT_EPISODES = 100  # episode_returns and the draws: the stats file's last 100 episodes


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
            "episode_returns": self.episode_returns[-KEPT_EPISODES:],
        }


class EpisodeDraws:
    """What each episode's model was: `randomize`'s draw (the last 100 episodes, as
    episode_returns; each key's factors in the order of its elements' names) and the whole-model
    scales in force. `randomized`: the env's RandomizedEnv (None: a nominal env)."""

    def __init__(self, randomized):
        self.randomized = randomized
        self.randomization = randomized.randomization if randomized is not None else None
        physics = self.randomization.physics if self.randomization is not None else ()
        self.elements = element_names(randomized.unwrapped.model, self.randomization) if physics else {}
        self.episodes: deque[dict] = deque(maxlen=KEPT_EPISODES)

    def add(self, episode: int) -> None:
        """Episode `episode` has just been reset: its draw."""
        if self.randomization is not None:
            self.episodes.append({"episode": episode, **self.randomized.current.to_dict(self.randomization)})

    def summary(self) -> dict:
        """model_scale, and randomize: null without a section, else the section, the elements each
        key draws for and the episodes' draws."""
        scale = self.randomized.scale if self.randomized is not None else NOMINAL
        if self.randomization is None:
            return {"model_scale": scale.to_dict(), "randomize": None}
        return {"model_scale": scale.to_dict(), "randomize": {
            "section": self.randomization.to_dict(), "elements": self.elements, "episodes": list(self.episodes)}}
