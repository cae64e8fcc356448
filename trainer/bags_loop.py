"""Offline DDPG from recorded bags, and the actor-learner loop (`trainer bags --watch`).

The learner side of the closed loop: transitions come from rosbag2/MCAP bags (read with
ddpg_ros.bags, no rclpy), actions are normalised from env units into the agent's [-1, 1],
and every `export_every` updates the actor is exported atomically to `actor.safetensors`,
which policy_node reloads. With `watch`, the bags are polled for new chunks (the recorder
closes one every flush period and splits into new files) between updates, so the data
keeps growing with the policy that collects it.

Optionally, every `eval_every` updates the actor is evaluated noise-free on the env, in
this process (Algorithm 1's evaluation episodes); the returns go to the learning curve
(CSV and PNG: return against environment steps, i.e. transitions ingested). Learning
statistics (critic and actor loss, mean Q of a batch) are read from the agent only every
`log_every` updates and written to `train_stats.csv`. The best evaluated actor, TensorBoard
scalars (against the update count) and summary.json: trainer.run_record.
"""

from __future__ import annotations

import contextlib
import csv
import math
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch
from tqdm import tqdm

from ddpg_ros.ddpg.agent import DDPGAgent
from ddpg_ros.bags import BagIngestor, Transitions, has_bag_data, loop_summaries
from ddpg_ros.ddpg.checkpoint import save_training
from ddpg_ros.ddpg.config import DDPGConfig
from ddpg_ros.envs import ActionScaler, make_env
from ddpg_ros.errors import UserInputError
from ddpg_ros.perturbation import TrainingPerturbation
from ddpg_ros.ddpg.replay import ReplayBuffer, ReplaySample
from ddpg_ros.run_files import CURVE_CSV, CURVE_PNG, POLICY_FILE, STATS_CSV, TRAINING_FILE
from trainer.curve import LearningCurve
from trainer.evaluation import evaluate
from trainer.gym_loop import policy_meta, write_actor
from trainer.run_record import RunRecord

if TYPE_CHECKING:  # rclpy: imported only with --publish-actor
    from trainer.actor_publisher import ActorPublisher

STATS_FIELDS = ("update", "transitions", "critic_loss", "actor_loss", "q_mean", "updates_per_s", "wall_s")


class NoDataError(UserInputError):
    """The bags held no usable transitions (the problems found say why)."""


def check_bag_dims(ingestor: BagIngestor, env_id: str, dims: tuple[int, int]) -> None:
    """NoDataError when the bags read so far hold other (obs dim, act dim) than the env's `dims`."""
    if ingestor.obs_dim is not None and (ingestor.obs_dim, ingestor.act_dim) != dims:
        raise NoDataError(f"the bags hold obs dim {ingestor.obs_dim} / act dim {ingestor.act_dim}, "
                          f"{env_id} has {dims[0]} / {dims[1]}")


@dataclass
class BagsRunOptions:
    updates: int
    export_every: int = 1000
    eval_every: int = 0  # 0: no evaluation
    eval_episodes: int = 5
    log_every: int = 500
    seed: int = 0
    watch: bool = False
    poll_every_s: float = 1.0
    # At most this many updates per transition ingested (None: no limit). With --watch it
    # keeps a fast learner from overfitting the first few episodes while the loop records.
    max_updates_per_transition: float | None = None
    target_return: float | None = None  # stop once the evaluation mean reaches it
    time_limit_s: float | None = None
    progress: bool = True
    tensorboard: Path | None = None  # TensorBoard scalars into this folder
    # Only the observation noise: a delay or drop has to be in the recorded data (sim_node's
    # inject_delay_ms / drop_rate), as it cannot be replayed into steps that already happened.
    perturbation: TrainingPerturbation = TrainingPerturbation()
    device: torch.device = torch.device("cpu")  # the learner's: networks, optimisers, each replay sample


@dataclass
class BagsResult:
    updates: int
    transitions: int
    wall_s: float
    updates_per_s: float
    exports: int
    eval_return_mean: float | None = None
    eval_return_std: float | None = None
    stopped_by: str = "updates"
    curve: list[dict] = field(default_factory=list)


@contextlib.contextmanager
def interrupts_deferred():
    """A Ctrl-C (SIGINT) during the block is raised once the block has finished. A KeyboardInterrupt
    in the middle of a bag read leaves the ingestor half-updated, and the final read after it
    never finished: once in a fresh CI run (tests/test_fleet_hosts.py), a trainer interrupted
    while reading the bag the recorder had just closed was still running 30 s later and was
    killed. Off the main thread, where no handler can be set, the block runs as it is."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught:
        raise KeyboardInterrupt


class EpisodeReturns:
    """Returns of the episodes in the recorded data (the exploring policy's), as they complete.
    An episode is (stream, episode number): every loop of a fleet numbers its episodes from 0."""

    def __init__(self):
        self._partial: dict[tuple[int, int], float] = {}
        self.completed: list[float] = []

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
            else:
                self._partial[key] = total

    def recent(self, n: int = 10) -> float:
        return float(np.mean(self.completed[-n:])) if self.completed else float("nan")


class TrainStats:
    """train_stats.csv: losses and mean Q every --log-every updates, with the update rate since the last row."""

    def __init__(self, path: Path, append: bool, start: float):
        """`start`: the run's start (monotonic), from which wall_s counts."""
        new = not (append and path.exists())
        self.file = path.open("w" if new else "a", newline="")
        self.writer = csv.DictWriter(self.file, STATS_FIELDS)
        if new:
            self.writer.writeheader()
        self.start = start
        self.begin(0)

    def begin(self, update: int) -> None:
        """Updates start now, at `update`: the first row's rate counts from here."""
        self.window_start, self.window_update = time.monotonic(), update

    def write(self, update: int, transitions: int, critic_loss: float, actor_loss: float, q_mean: float) -> dict:
        now = time.monotonic()
        since = update - self.window_update
        row = dict(update=update, transitions=transitions, critic_loss=round(critic_loss, 5),
                   actor_loss=round(actor_loss, 5), q_mean=round(q_mean, 4),
                   updates_per_s=round(since / max(now - self.window_start, 1e-9), 1),
                   wall_s=round(now - self.start, 2))
        self.begin(update)
        self.writer.writerow(row)
        self.file.flush()
        return row

    def __enter__(self) -> "TrainStats":
        return self

    def __exit__(self, *exc) -> None:
        self.file.close()


class BatchObservationNoise:
    """`trainer bags --obs-noise S`: Gaussian noise on each sampled batch's states and next
    states (drawn independently, as two sensor readings are), S times each dimension's std over
    the data read so far. The stored data stays clean."""

    def __init__(self, obs_noise: float, seed: int):
        self.obs_noise, self.scale = obs_noise, None
        self.generator = torch.Generator().manual_seed(seed)

    def fit(self, observations: torch.Tensor) -> None:
        if self.obs_noise > 0 and len(observations) > 1:
            self.scale = observations.std(dim=0) * self.obs_noise

    def __call__(self, batch: ReplaySample) -> ReplaySample:
        if self.scale is None:
            return batch
        for states in (batch.obs, batch.next_obs):  # the sample's own tensors, refilled by the next sample
            # Drawn on the CPU generator, so that a seed gives the same noise on every device.
            states.add_((torch.randn(states.shape, generator=self.generator) * self.scale).to(states.device))
        return batch


class BagsTrainer:
    def __init__(self, paths: list[Path], out: Path, config: DDPGConfig, env_id: str,
                 options: BagsRunOptions, agent: DDPGAgent | None = None, start_update: int = 0,
                 start_exports: int = 0, ingestor: BagIngestor | None = None,
                 preloaded: Transitions | None = None, log=tqdm.write, actor_publisher: ActorPublisher | None = None):
        """`ingestor`/`preloaded`: bags already read (by the CLI, to check them before writing);
        `actor_publisher`: --publish-actor's, which each export is also published with."""
        self.paths = [Path(p) for p in paths]
        self.out = Path(out)
        self.config = config
        self.env_id = env_id
        self.opt = options
        self.log = log
        self.actor_publisher = actor_publisher
        self.env = make_env(env_id, seed=options.seed)
        self.obs_dim = self.env.observation_space.shape[0]
        self.act_dim = self.env.action_space.shape[0]
        self.scaler = ActionScaler(self.env.action_space.low, self.env.action_space.high)
        self.resumed = agent is not None
        self.agent = agent or DDPGAgent(self.obs_dim, self.act_dim, config, seed=options.seed, device=options.device)
        self.replay = ReplayBuffer(self.obs_dim, self.act_dim, config.buffer_size, config.batch_size,
                                   seed=options.seed, device=options.device)
        self.ingestor = ingestor or BagIngestor(self.paths)
        self._preloaded = preloaded
        self.update = start_update
        self.exports = start_exports
        self._exported_at: int | None = None
        self.transitions = 0
        self.episodes = EpisodeReturns()
        self._problems_shown = 0
        self._streams_shown: set[str] = set()
        self.min_transitions = max(config.batch_size, config.learning_starts)
        self.last_eval: tuple[float, float] | None = None  # (mean, std) of the latest evaluation
        self._waiting_logged = False
        self._noise = BatchObservationNoise(options.perturbation.obs_noise, options.seed)
        self.record = RunRecord(self.out, "bags", env_id, options.seed, config, options.tensorboard,
                                resumed_at=start_update if self.resumed else None,
                                bags=[str(p) for p in self.paths], watch=options.watch, updates_asked=options.updates,
                                training_perturbation=options.perturbation.to_dict(), device=str(options.device))

    # --- data ------------------------------------------------------------------------
    def ingest(self, final: bool = False) -> int:
        if self._preloaded is not None:
            new, self._preloaded = self._preloaded, None
        elif self.opt.watch and not final and not any(has_bag_data(p) for p in self.paths):
            return 0  # the recorder has not written its first file yet
        else:
            new = self.ingestor.poll(final=final)
        self._report()
        if not len(new):
            return 0
        check_bag_dims(self.ingestor, self.env_id, (self.obs_dim, self.act_dim))
        actions = np.clip(self.scaler.to_normalised(new.actions), -1.0, 1.0).astype(np.float32)
        obs, _, rewards, next_obs, terminated = new.replay_arrays()
        self.replay.add_batch(obs, actions, rewards, next_obs, terminated)
        if self.config.network.normalize_observations and not self.resumed and not self.transitions:
            self._set_observation_statistics(obs)
        self.transitions += len(new)
        self.episodes.add(new)
        self._noise.fit(self.replay.obs[:len(self.replay)])
        return len(new)

    def _set_observation_statistics(self, obs: np.ndarray) -> None:
        """The dataset's state mean and std (+1e-3, as TD3+BC), fixed from the first data read (all
        of it, offline; with --watch the first poll's) and saved with the networks."""
        mean, std = obs.mean(axis=0), obs.std(axis=0) + 1e-3
        self.agent.set_observation_statistics(mean, std)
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

    # --- outputs ---------------------------------------------------------------------
    def _meta(self):
        return policy_meta(self.env, self.env_id, self.config, self.update, version=self.exports)

    def export(self) -> None:
        """The training checkpoint for --resume, then the actor for policy_node (each atomic).
        In this order a kill between the two leaves the checkpoint ahead of the actor, never
        behind: a resumed run then exports nothing older than the actor policy_node runs."""
        self.exports += 1
        self._exported_at = self.update
        meta = self._meta()
        save_training(self.out / TRAINING_FILE, self.agent, meta,
                      {"update": self.update, "exports": self.exports, "transitions": self.transitions,
                       "perturbation": self.opt.perturbation.to_dict()})
        write_actor(self.out, self.agent.actor, meta, self.actor_publisher)

    # --- the loop --------------------------------------------------------------------
    def _starved(self) -> bool:
        if len(self.replay) < self.min_transitions:
            return True
        limit = self.opt.max_updates_per_transition
        return limit is not None and self.update >= limit * self.transitions

    def _poll_watched(self, bar) -> bool:
        """--watch: read what the recorder added (waiting a little if starved); True if updates may go on."""
        if self._starved():
            if not self._waiting_logged and len(self.replay) < self.min_transitions:
                self.log(f"trainer: waiting for data: {len(self.replay)} transitions, updates start "
                         f"at {self.min_transitions}")
                self._waiting_logged = True
            time.sleep(min(self.opt.poll_every_s, 0.2))
        with interrupts_deferred():
            self.ingest()
        bar.set_postfix_str(f"data {self.transitions}", refresh=False)
        return not self._starved()

    def _log_statistics(self, stats: TrainStats, bar) -> None:
        u = self.update
        row = stats.write(u, self.transitions, float(self.agent.last_critic_loss),
                          float(self.agent.last_actor_loss), self.agent.mean_q(self.replay.sample().obs))
        self.record.scalars.add(u, {"train/critic_loss": row["critic_loss"], "train/actor_loss": row["actor_loss"],
                                    "train/q_mean": row["q_mean"], "time/updates_per_s": row["updates_per_s"]})
        bar.set_postfix_str(f"data {self.transitions} critic {row['critic_loss']:.3g} "
                            f"actor {row['actor_loss']:.3g} Q {row['q_mean']:.3g}", refresh=False)
        if not self.opt.progress:
            self.log(f"update {u:>7d}  data {self.transitions:>7d}  critic loss {row['critic_loss']:9.4f}"
                     f"  actor loss {row['actor_loss']:9.3f}  Q {row['q_mean']:9.3f}"
                     f"  ({row['updates_per_s']:.0f} upd/s)")

    def _train(self, curve: LearningCurve | None, stats: TrainStats, start: float) -> str:
        """Updates until a stop condition; what stopped them."""
        opt = self.opt
        bar = tqdm(total=opt.updates, initial=self.update, disable=not opt.progress, unit="upd",
                   dynamic_ncols=True, mininterval=1.0)
        next_poll = time.monotonic() + opt.poll_every_s
        stats.begin(self.update)
        try:
            while self.update < opt.updates:
                now = time.monotonic()
                if opt.time_limit_s is not None and now - start >= opt.time_limit_s:
                    return "time limit"
                if opt.watch and (now >= next_poll or self._starved()):
                    may_update = self._poll_watched(bar)
                    next_poll = time.monotonic() + opt.poll_every_s
                    if not may_update:
                        continue
                self.agent.update(self._noise(self.replay.sample()))
                self.update += 1
                bar.update(1)
                if self.update % opt.log_every == 0:
                    self._log_statistics(stats, bar)
                if self.update % opt.export_every == 0:
                    self.export()
                if curve is not None and self.update % opt.eval_every == 0:
                    self.last_eval = self._evaluate(curve, start)
                    if opt.target_return is not None and self.last_eval[0] >= opt.target_return:
                        return f"target return {opt.target_return:g} reached"
            return "updates"
        except KeyboardInterrupt:
            return "interrupted"
        finally:
            bar.close()

    def _start(self, curve: LearningCurve | None, start: float) -> None:
        """The first export (so a policy_node can start collecting), the curve's starting point, the data so far."""
        self.export()
        self.log(f"trainer: exported the {'resumed' if self.resumed else 'initial'} actor to {self.out / POLICY_FILE}")
        if curve is not None and not self.resumed:
            self.last_eval = self._evaluate(curve, start)  # the initial actor
        self.ingest(final=not self.opt.watch)
        if not self.opt.watch:
            self.min_transitions = self.config.batch_size  # all the data there will be is here
            self.log(f"trainer: {self.ingestor.stats.summary()}")

    def _finish(self, curve: LearningCurve | None, start: float, stopped_by: str) -> None:
        """What completed since the last poll, the last export and the last evaluation."""
        if self.opt.watch:
            # Not final: the recorder may still be writing, and its open file is not
            # truncated, only unfinished.
            try:
                self.ingest()
            except NoDataError:
                pass
        for line in loop_summaries(self.ingestor.stats.streams):  # each robot's share of the data
            self.log(f"trainer: {line}")
        if self.update != self._exported_at:
            self.export()
        if curve is not None and self.update > 0 and stopped_by != "interrupted":
            evaluated_last = self.last_eval is not None and self.update % self.opt.eval_every == 0
            if not evaluated_last:
                self.last_eval = self._evaluate(curve, start)
        self.env.close()

    def run(self) -> BagsResult:
        self.out.mkdir(parents=True, exist_ok=True)
        curve = LearningCurve(self.out / CURVE_CSV, resume=self.resumed) if self.opt.eval_every else None
        start = time.monotonic()
        with TrainStats(self.out / STATS_CSV, append=self.resumed, start=start) as stats:
            self._start(curve, start)
            stopped_by = self._train(curve, stats, start)
        wall = time.monotonic() - start
        self._finish(curve, start, stopped_by)
        self.record.write_summary(updates=self.update, transitions=self.transitions, wall_s=round(wall, 2),
                                  updates_per_s=round(self.update / max(wall, 1e-9), 1), stopped_by=stopped_by)
        self.record.close()
        last = self.last_eval
        return BagsResult(
            updates=self.update, transitions=self.transitions, wall_s=wall,
            updates_per_s=self.update / max(wall, 1e-9), exports=self.exports,
            eval_return_mean=last[0] if last else None, eval_return_std=last[1] if last else None,
            stopped_by=stopped_by, curve=list(curve.rows) if curve else [],
        )

    def _evaluate(self, curve: LearningCurve, start: float) -> tuple[float, float]:
        returns = evaluate(self.agent, self.env, self.scaler, self.opt.eval_episodes, self.opt.seed)
        wall = time.monotonic() - start
        mean, std = float(returns.mean()), float(returns.std())
        self.record.evaluated(self.update, mean, std, self.agent.actor, self._meta())
        row = dict(step=self.transitions, episodes=len(self.episodes.completed),
                   eval_return_mean=mean, eval_return_std=std, train_return_recent=self.episodes.recent(),
                   wall_s=round(wall, 2), steps_per_s=round(self.transitions / max(wall, 1e-9), 1),
                   best_return_mean=self.record.best.return_mean, best_step=self.record.best.step)
        curve.append(**row)
        self.record.scalars.add(self.update, {"rollout/ep_rew_mean": row["train_return_recent"]})
        self.record.write_summary(updates=self.update, transitions=self.transitions, wall_s=row["wall_s"])
        curve.plot(self.out / CURVE_PNG, f"DDPG ({self.config.preset}) from bags on {self.env_id}")
        explore = row["train_return_recent"]
        self.log(f"update {self.update:>7d}  data {self.transitions:>7d} steps  eval return "
                 f"{row['eval_return_mean']:9.2f} +- {row['eval_return_std']:7.2f}"
                 + (f"  (exploring loop: {explore:9.2f})" if not math.isnan(explore) else "")
                 + f"  t={wall:.0f}s")
        return row["eval_return_mean"], row["eval_return_std"]


def env_id_of(ingestor: BagIngestor) -> str | None:
    """The env id (the observations' header.frame_id) of the first stream read so far."""
    for info in ingestor.stats.streams.values():
        if info.env_id and not info.skipped:
            return info.env_id
    return None
