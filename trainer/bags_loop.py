"""Offline DDPG from recorded bags, and the actor-learner loop (`trainer bags --watch`).

The learner side of the closed loop: transitions come from rosbag2/MCAP bags (read with
ddpg_ros.bags, no rclpy, by trainer.bags_data), and every `export_every` updates the actor is
exported atomically to `actor.safetensors`, which policy_node reloads. With `watch`, the bags are
polled for new chunks (the recorder closes one every flush period and splits into new files)
between updates, so the data keeps growing with the policy that collects it.

Optionally, every `eval_every` updates the actor is evaluated noise-free on the env, in
this process (Algorithm 1's evaluation episodes); the returns go to the learning curve
(CSV and PNG: return against environment steps, i.e. transitions ingested). Learning
statistics (critic and actor loss, mean Q of a batch) are read from the agent only every
`log_every` updates and written to `train_stats.csv`. The run's files: trainer.outputs.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import torch
from tqdm import tqdm

from ddpg_ros.ddpg.agent import DDPGAgent
from ddpg_ros.bags import BagIngestor, Transitions, loop_summaries
from ddpg_ros.ddpg.config import DDPGConfig
from ddpg_ros.ddpg.action_scaler import ActionScaler
from ddpg_ros.envs import make_env
from ddpg_ros.ddpg.replay import ReplayBuffer, ReplaySample
from ddpg_ros.run_files import POLICY_FILE, STATS_CSV
from trainer.bags_data import BagsData, NoDataError
from trainer.evaluation import evaluate, first_eval_seed, noise_free
from trainer.interrupts import interrupts_deferred
from trainer.outputs import RunOutputs, TrainStats, policy_meta
from trainer.run_options import BagsRunOptions
from trainer.run_record import RunRecord

if TYPE_CHECKING:  # rclpy: imported only with --publish-actor
    from trainer.actor_publisher import ActorPublisher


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
    """The updates of one `trainer bags` run, from the data BagsData reads, until a stop condition."""

    def __init__(self, paths: list[Path], out: Path, config: DDPGConfig, env_id: str,
                 options: BagsRunOptions, agent: DDPGAgent | None = None, start_update: int = 0,
                 start_exports: int = 0, ingestor: BagIngestor | None = None,
                 preloaded: Transitions | None = None, log=tqdm.write, actor_publisher: ActorPublisher | None = None):
        """`ingestor`/`preloaded`: bags already read (by the CLI, to check them before writing);
        `actor_publisher`: --publish-actor's, which each export is also published with."""
        self.paths, self.out, self.config, self.env_id = [Path(p) for p in paths], Path(out), config, env_id
        self.opt, self.log = options, log
        self.env = make_env(env_id, seed=options.seed)
        obs_dim, act_dim = self.env.observation_space.shape[0], self.env.action_space.shape[0]
        self.scaler = ActionScaler(self.env.action_space.low, self.env.action_space.high)
        self.resumed = agent is not None
        self.agent = agent or DDPGAgent(obs_dim, act_dim, config, seed=options.seed, device=options.device)
        self.replay = ReplayBuffer(obs_dim, act_dim, config.buffer_size, config.batch_size,
                                   seed=options.seed, device=options.device)
        normalise = config.network.normalize_observations and not self.resumed
        self.data = BagsData(self.paths, self.env, env_id, self.replay, options.watch, log, ingestor, preloaded,
                             self.agent.set_observation_statistics if normalise else None)
        self.update, self.exports = start_update, start_exports
        self._exported_at: int | None = None
        self.min_transitions = max(config.batch_size, config.learning_starts)
        self.last_eval: tuple[float, float] | None = None  # (mean, std) of the latest evaluation
        self._waiting_logged = False
        self._noise = BatchObservationNoise(options.perturbation.obs_noise, options.seed)
        self.record = RunRecord(self.out, "bags", env_id, options.seed, config, options.tensorboard,
                                resumed_at=start_update if self.resumed else None,
                                bags=[str(p) for p in self.paths], watch=options.watch, updates_asked=options.updates,
                                training_perturbation=options.perturbation.to_dict(), device=str(options.device))
        title = f"DDPG ({config.preset}) from bags on {env_id}" if options.eval_every else None
        self.outputs = RunOutputs(self.out, self.record, title, resume=self.resumed, publisher=actor_publisher,
                                  video=options.video, log=log)

    @property
    def transitions(self) -> int:
        return self.data.transitions

    def ingest(self, final: bool = False) -> int:
        """New data into the replay (BagsData.ingest), and the --obs-noise scale refitted to it."""
        new = self.data.ingest(final)
        if new:
            self._noise.fit(self.replay.obs[:len(self.replay)])
        return new

    def _meta(self):
        return policy_meta(self.env, self.env_id, self.config, self.update, version=self.exports)

    def export(self) -> None:
        """The checkpoint and the actor (RunOutputs.export)."""
        self.exports += 1
        self._exported_at = self.update
        self.outputs.export(self.agent, self._meta(), {
            "update": self.update, "exports": self.exports, "transitions": self.transitions,
            "perturbation": self.opt.perturbation.to_dict()})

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
                     f"  ({row['updates_per_s']:.0f} upd/s){self._exploring()}")

    def _exploring(self) -> str:
        """Each loop's recent exploring return (its last 10 episodes), for the losses line: the
        losses alone do not say whether the loops get better."""
        recent = self.data.recent_returns()
        if not recent:
            return ""
        if list(recent) == ["/"]:
            return f"  exploring return {recent['/']:.1f}"
        return "  exploring return " + " ".join(f"{loop} {value:.1f}" for loop, value in recent.items())

    def _update_once(self, stats: TrainStats, bar, start: float) -> str | None:
        """One update, with the statistics, export and evaluation it is due; what stops the
        run when the evaluation reached the target return, else None."""
        opt = self.opt
        self.agent.update(self._noise(self.replay.sample()))
        self.update += 1
        bar.update(1)
        if self.update % opt.log_every == 0:
            self._log_statistics(stats, bar)
        if self.update % opt.export_every == 0:
            self.export()
        if self.outputs.curve is not None and self.update % opt.eval_every == 0:
            self.last_eval = self._evaluate(start)
            if opt.target_return is not None and self.last_eval[0] >= opt.target_return:
                return f"target return {opt.target_return:g} reached"
        return None

    def _train(self, stats: TrainStats, start: float) -> str:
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
                with interrupts_deferred():  # a Ctrl-C stops the loop between two updates
                    reached = self._update_once(stats, bar, start)
                if reached:
                    return reached
            return "updates"
        except KeyboardInterrupt:
            return "interrupted"
        finally:
            bar.close()

    def _start(self, start: float) -> None:
        """The first export (so a policy_node can start collecting), the curve's starting point, the data so far."""
        self.export()
        self.log(f"trainer: exported the {'resumed' if self.resumed else 'initial'} actor to {self.out / POLICY_FILE}")
        if self.outputs.curve is not None and not self.resumed:
            self.last_eval = self._evaluate(start)  # the initial actor
        self.ingest(final=not self.opt.watch)
        if not self.opt.watch:
            self.min_transitions = self.config.batch_size  # all the data there will be is here
            self.log(f"trainer: {self.data.ingestor.stats.summary()}")

    def _finish(self, start: float, stopped_by: str) -> None:
        """What completed since the last poll, the last export and the last evaluation."""
        if self.opt.watch:
            # Not final: the recorder may still be writing, and its open file is not
            # truncated, only unfinished.
            try:
                self.ingest()
            except NoDataError:
                pass
        for line in loop_summaries(self.data.ingestor.stats.streams):  # each robot's share of the data
            self.log(f"trainer: {line}")
        if self.update != self._exported_at:
            self.export()
        if self.outputs.curve is not None and self.update > 0 and stopped_by != "interrupted":
            evaluated_last = self.last_eval is not None and self.update % self.opt.eval_every == 0
            if not evaluated_last:
                self.last_eval = self._evaluate(start)
        self.env.close()

    def run(self) -> BagsResult:
        start = time.monotonic()
        with TrainStats(self.out / STATS_CSV, append=self.resumed, start=start) as stats:
            self._start(start)
            stopped_by = self._train(stats, start)
        wall = time.monotonic() - start
        self._finish(start, stopped_by)
        self.record.write_summary(updates=self.update, transitions=self.transitions, wall_s=round(wall, 2),
                                  updates_per_s=round(self.update / max(wall, 1e-9), 1), stopped_by=stopped_by)
        self.outputs.close()
        last, curve = self.last_eval, self.outputs.curve
        return BagsResult(
            updates=self.update, transitions=self.transitions, wall_s=wall,
            updates_per_s=self.update / max(wall, 1e-9), exports=self.exports,
            eval_return_mean=last[0] if last else None, eval_return_std=last[1] if last else None,
            stopped_by=stopped_by, curve=list(curve.rows) if curve else [],
        )

    def _evaluate(self, start: float) -> tuple[float, float]:
        returns = evaluate(self.agent, self.env, self.scaler, self.opt.eval_episodes, self.opt.seed)
        wall = time.monotonic() - start
        mean, std = float(returns.mean()), float(returns.std())
        if self.outputs.keep_if_best(self.update, mean, std, self.agent.actor, self._meta()):
            self.outputs.clip_of_best(self.update, self.env, noise_free(self.agent, self.scaler),
                                      first_eval_seed(self.opt.seed))
        episodes = self.data.episodes
        row = self.outputs.add_curve_row(
            step=self.transitions, episodes=len(episodes.completed), eval_return_mean=mean, eval_return_std=std,
            train_return_recent=episodes.recent(), wall_s=round(wall, 2),
            steps_per_s=round(self.transitions / max(wall, 1e-9), 1))
        self.record.scalars.add(self.update, {"rollout/ep_rew_mean": row["train_return_recent"]})
        self.record.write_summary(updates=self.update, transitions=self.transitions, wall_s=row["wall_s"])
        explore = row["train_return_recent"]
        self.log(f"update {self.update:>7d}  data {self.transitions:>7d} steps  eval return "
                 f"{row['eval_return_mean']:9.2f} +- {row['eval_return_std']:7.2f}"
                 + (f"  (exploring loop: {explore:9.2f})" if not math.isnan(explore) else "")
                 + f"  t={wall:.0f}s")
        return row["eval_return_mean"], row["eval_return_std"]
