"""What `trainer bags` reads: the bags' (or a robot's logs') transitions into the replay, with
the actions normalised from env units into the agent's [-1, 1], each problem and each new stream
reported as it is found, and the exploring episodes' returns counted as they complete."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from ddpg_ros.bags import BagIngestor, Transitions, has_bag_data
from ddpg_ros.bags.reader import natural_key
from ddpg_ros.ddpg.action_scaler import ActionScaler
from ddpg_ros.errors import UserInputError
from ddpg_ros.ddpg.replay import ReplayBuffer


class NoDataError(UserInputError):
    """The bags held no usable transitions (the problems found say why)."""


def check_bag_dims(ingestor: BagIngestor, env_id: str, dims: tuple[int, int]) -> None:
    """NoDataError when the bags read so far hold other (obs dim, act dim) than the env's `dims`."""
    if ingestor.obs_dim is not None and (ingestor.obs_dim, ingestor.act_dim) != dims:
        raise NoDataError(f"the bags hold obs dim {ingestor.obs_dim} / act dim {ingestor.act_dim}, "
                          f"{env_id} has {dims[0]} / {dims[1]}")


def env_id_of(ingestor: BagIngestor) -> str | None:
    """The env id (the observations' header.frame_id) of the first stream read so far."""
    for info in ingestor.stats.streams.values():
        if info.env_id and not info.skipped:
            return info.env_id
    return None


class EpisodeReturns:
    """Returns of the episodes in the recorded data (the exploring policy's), as they complete.
    An episode is (stream, episode number): every loop of a fleet numbers its episodes from 0."""

    def __init__(self):
        self._partial: dict[tuple[int, int], float] = {}
        self.completed: list[float] = []
        self.completed_streams: list[int] = []  # the stream of each in `completed`

    def add(self, t: Transitions) -> None:
        if not len(t):
            return
        keys = np.stack([t.stream.astype(np.int64), t.episode.astype(np.int64)], axis=1)
        episodes, inverse = np.unique(keys, axis=0, return_inverse=True)
        inverse = inverse.ravel()  # (n, 1) in some numpy 2 releases
        sums = np.bincount(inverse, weights=t.rewards.astype(np.float64))
        ended = np.zeros(len(episodes), bool)
        ended[inverse[t.terminated | t.next_truncated]] = True
        for key, s, done in zip(map(tuple, episodes.tolist()), sums.tolist(), ended.tolist()):
            total = self._partial.pop(key, 0.0) + s
            if done:
                self.completed.append(total)
                self.completed_streams.append(key[0])
            else:
                self._partial[key] = total

    def recent(self, n: int = 10) -> float:
        return float(np.mean(self.completed[-n:])) if self.completed else float("nan")

    def recent_by_loop(self, loops: list[str], n: int = 10) -> dict[str, float]:
        """The mean of each loop's last `n` completed returns, for the loops with one; `loops[k]`
        is stream k's loop (a loop recorded into several bags is one)."""
        returns: dict[str, list[float]] = {}
        for stream, total in zip(self.completed_streams, self.completed):
            returns.setdefault(loops[stream] if stream < len(loops) else "/", []).append(total)
        return {loop: float(np.mean(r[-n:])) for loop, r in returns.items()}


class BagsData:
    """The bags at `paths` read into `replay`, for actions of `env`'s bounds and sizes."""

    def __init__(self, paths: list[Path], env, env_id: str, replay: ReplayBuffer, watch: bool, log: Callable,
                 ingestor: BagIngestor | None = None, preloaded: Transitions | None = None,
                 set_observation_statistics: Callable | None = None):
        """`ingestor`/`preloaded`: bags already read (by the CLI, to check them before writing);
        `set_observation_statistics(mean, std)`: the agent's, called once with the first data's
        (--normalize-observations on a new run), else None."""
        self.paths, self.env_id, self.replay, self.watch, self.log = paths, env_id, replay, watch, log
        self.dims = (env.observation_space.shape[0], env.action_space.shape[0])
        self.scaler = ActionScaler(env.action_space.low, env.action_space.high)
        self.ingestor = ingestor or BagIngestor(paths)
        self._preloaded = preloaded
        self._set_statistics = set_observation_statistics
        self.transitions = 0
        self.episodes = EpisodeReturns()
        self._problems_shown = 0
        self._streams_shown: set[str] = set()

    def ingest(self, final: bool = False) -> int:
        """What is new in the bags (with `final`, what an unfinished file holds too) into the replay; how many."""
        if self._preloaded is not None:
            new, self._preloaded = self._preloaded, None
        elif self.watch and not final and not any(has_bag_data(p) for p in self.paths):
            return 0  # the recorder has not written its first file yet
        else:
            new = self.ingestor.poll(final=final)
        self._report()
        if not len(new):
            return 0
        check_bag_dims(self.ingestor, self.env_id, self.dims)
        actions = np.clip(self.scaler.to_normalised(new.actions), -1.0, 1.0).astype(np.float32)
        obs, _, rewards, next_obs, terminated = new.replay_arrays()
        self.replay.add_batch(obs, actions, rewards, next_obs, terminated)
        if self._set_statistics is not None and not self.transitions:
            self._set_observation_statistics(obs)
        self.transitions += len(new)
        self.episodes.add(new)
        return len(new)

    def recent_returns(self) -> dict[str, float]:
        """Each loop's recent exploring return (EpisodeReturns.recent_by_loop), in the loops' order."""
        loops = [info.namespace or "/" for info in self.ingestor.stats.streams.values()]
        recent = self.episodes.recent_by_loop(loops)
        return {loop: recent[loop] for loop in sorted(recent, key=natural_key)}

    def _set_observation_statistics(self, obs: np.ndarray) -> None:
        """The dataset's state mean and std (+1e-3, as TD3+BC), fixed from the first data read (all
        of it, offline; with --watch the first poll's) and saved with the networks."""
        mean, std = obs.mean(axis=0), obs.std(axis=0) + 1e-3
        self._set_statistics(mean, std)
        self.log(f"trainer: observations normalised by the statistics of {len(obs)} states "
                 f"(std {float(std.min()):.3g} .. {float(std.max()):.3g})")

    def _report(self) -> None:
        stats = self.ingestor.stats
        for problem in stats.problems[self._problems_shown:]:
            self.log(f"trainer: skipped: {problem}")
        self._problems_shown = len(stats.problems)
        for key, info in stats.streams.items():
            if key not in self._streams_shown and info.env_id and info.act_dim is not None:
                self._streams_shown.add(key)
                note = "" if info.env_id == self.env_id else f" (training for {self.env_id}: sizes must match)"
                self.log(f"trainer: reading {info.bag} {info.namespace or '/'}: env {info.env_id}, "
                         f"obs dim {info.obs_dim}, act dim {info.act_dim}{note}")
