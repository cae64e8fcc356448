"""Algorithm 1 of Lillicrap et al. (2015) in-process on a gymnasium environment.

For each step: act with exploration noise, store the transition, sample a batch and
update critic, actor and targets. Every `eval_every` steps: noise-free evaluation
episodes (unperturbed), a learning-curve row, a training checkpoint, a policy file, the best actor when
the evaluation is the best so far, and summary.json (trainer.run_record); every
`TRAIN_SCALARS_EVERY` steps the losses, mean Q and exploration scale go to TensorBoard.
With a TrainingPerturbation the exploring env is a PerturbedEnv: the actor learns from what
a noisy, delayed loop would show it, and the replay holds those observations.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch
from tqdm import tqdm

from ddpg_ros.ddpg.agent import DDPGAgent
from ddpg_ros.ddpg.checkpoint import PolicyMeta, save_policy, save_training
from ddpg_ros.ddpg.config import DDPGConfig
from ddpg_ros.envs import ActionScaler, env_for_actor, env_identity, make_env
from ddpg_ros.perturbation import PerturbedEnv, TrainingPerturbation
from ddpg_ros.ddpg.replay import ReplayBuffer
from ddpg_ros.run_files import CURVE_CSV, CURVE_PNG, POLICY_FILE, TRAINING_FILE
from trainer.curve import LearningCurve
from trainer.evaluation import evaluate
from trainer.run_record import RunRecord

if TYPE_CHECKING:  # rclpy: imported only with --publish-actor
    from trainer.actor_publisher import ActorPublisher

TRAIN_SCALARS_EVERY = 1000  # steps; reading the losses back costs a few microseconds


@dataclass
class RunResult:
    eval_return_mean: float
    eval_return_std: float
    steps: int
    train_wall_s: float
    steps_per_s: float
    interrupted: bool = False   # a Ctrl-C ended it: evaluated and saved where it stopped


@dataclass
class EpisodeTally:
    """Exploration episodes as they complete: how many, and the last ten returns."""

    episodes: int = 0
    current_return: float = 0.0
    recent: list[float] = field(default_factory=list)

    def add(self, reward: float, done: bool) -> None:
        self.current_return += reward
        if done:
            self.recent = (self.recent + [self.current_return])[-10:]
            self.episodes += 1
            self.current_return = 0.0

    def recent_mean(self) -> float:
        return float(np.mean(self.recent)) if self.recent else float("nan")


def policy_meta(env, env_id: str, config: DDPGConfig, step: int, version: int) -> PolicyMeta:
    """The policy file's description of an actor for `env` (its own observation: the base
    env's, whatever the wrappers the training saw it through)."""
    env_id, task_digest = env_identity(env, env_id)
    return PolicyMeta(
        env_id=env_id, obs_dim=env.unwrapped.observation_space.shape[0], act_dim=env.action_space.shape[0],
        action_low=env.action_space.low.tolist(), action_high=env.action_space.high.tolist(),
        config=config, step=step, policy_version=version, task_digest=task_digest,
    )


def write_actor(out: Path, actor, meta: PolicyMeta, publisher: ActorPublisher | None) -> None:
    """actor.safetensors for policy_node (atomically) and, with --publish-actor, the same bytes on its topic."""
    save_policy(out / POLICY_FILE, actor, meta)
    if publisher is not None:
        publisher.publish_file(out / POLICY_FILE, meta)


class GymRun:
    """One training run's state: envs, agent, replay, curve, and the outputs in `out`."""

    def __init__(self, env_id: str, steps: int, config: DDPGConfig, out: Path, seed: int,
                 agent: DDPGAgent | None, start_step: int, record: RunRecord, perturbation: TrainingPerturbation,
                 actor_publisher: ActorPublisher | None = None, device: torch.device = torch.device("cpu")):
        """`agent`: a resumed one (already on `device`, the learner's), else None for a new one."""
        self.env_id, self.steps, self.config, self.out, self.seed = env_id, steps, config, Path(out), seed
        self.record, self.perturbation, self.actor_publisher = record, perturbation, actor_publisher
        self.out.mkdir(parents=True, exist_ok=True)
        self.env = make_env(env_id, seed=seed)
        if perturbation.active:  # noise in units of the running std of what the env shows
            self.env = PerturbedEnv(self.env, perturbation, obs_scale=None, seed=seed)
        self.env = env_for_actor(self.env, config)
        self.eval_env = env_for_actor(make_env(env_id), config)
        obs_dim, self.act_dim = self.env.observation_space.shape[0], self.env.action_space.shape[0]
        self.scaler = ActionScaler(self.env.action_space.low, self.env.action_space.high)
        resumed = agent is not None
        self.agent = agent or DDPGAgent(obs_dim, self.act_dim, config, seed=seed, device=device)
        self.replay = ReplayBuffer(obs_dim, self.act_dim, min(config.buffer_size, steps), config.batch_size, seed=seed,
                                   device=device)
        self.curve = LearningCurve(self.out / CURVE_CSV, resume=resumed)
        # A resumed run has a trained actor: it explores with it, never with random actions.
        self.random_until = start_step if resumed else config.learning_starts
        self.tally = EpisodeTally()

    def step(self, step: int, obs: np.ndarray) -> np.ndarray:
        """One environment step and its update; the observation to act on next."""
        agent = self.agent
        if step < self.random_until:
            action = agent.rng.uniform(-1.0, 1.0, self.act_dim)
        else:
            action = agent.act(obs, explore=True)
        next_obs, reward, terminated, truncated, _ = self.env.step(self.scaler.to_env(action))
        self.replay.add(obs, action, reward, next_obs, terminated)
        self.tally.add(float(reward), terminated or truncated)
        if terminated or truncated:
            next_obs, _ = self.env.reset()
            agent.reset_noise()
        if step >= self.random_until and len(self.replay) >= self.config.batch_size:
            agent.update(self.replay.sample())
            if step % self.config.param_noise_adapt_every == 0:
                agent.noise.adapt(lambda: self.replay.sample().obs)
            if (step + 1) % TRAIN_SCALARS_EVERY == 0 and self.record.scalars.enabled:
                self.record.scalars.add(step + 1, {
                    "train/critic_loss": float(agent.last_critic_loss), "train/actor_loss": float(agent.last_actor_loss),
                    "train/q_mean": agent.mean_q(self.replay.sample().obs), "train/exploration_scale": agent.noise.sigma})
        return next_obs

    def evaluate_and_save(self, step: int, eval_episodes: int, train_wall: float, done_steps: int) -> dict:
        """Noise-free episodes, a curve row (returned), the policy file and the training checkpoint."""
        returns = evaluate(self.agent, self.eval_env, self.scaler, eval_episodes, self.seed)
        mean, std, config = float(returns.mean()), float(returns.std()), self.config
        meta = policy_meta(self.env, self.env_id, config, step, version=len(self.curve.rows) + 1)
        self.record.evaluated(step, mean, std, self.agent.actor, meta)
        row = dict(
            step=step, episodes=self.tally.episodes, eval_return_mean=mean, eval_return_std=std,
            train_return_recent=self.tally.recent_mean(),
            wall_s=round(train_wall, 3), steps_per_s=round(done_steps / max(train_wall, 1e-9), 1),
            best_return_mean=self.record.best.return_mean, best_step=self.record.best.step,
        )
        self.curve.append(**row)
        self.curve.plot(self.out / CURVE_PNG, f"DDPG ({config.preset}, {config.noise} noise) on {self.env_id}")
        # The checkpoint first: a kill between the two never leaves the actor ahead of --resume.
        save_training(self.out / TRAINING_FILE, self.agent, meta, {
            "step": step, "episodes": self.tally.episodes, "perturbation": self.perturbation.to_dict()})
        write_actor(self.out, self.agent.actor, meta, self.actor_publisher)
        self.record.scalars.add(step, {"rollout/ep_rew_mean": row["train_return_recent"], "time/fps": row["steps_per_s"]})
        self.record.write_summary(steps=step, episodes=self.tally.episodes, train_wall_s=row["wall_s"],
                                  steps_per_s=row["steps_per_s"])
        return row

    def close(self) -> None:
        self.env.close()
        self.eval_env.close()


def train_gym(env_id: str, steps: int, config: DDPGConfig, out: Path, seed: int = 0, eval_every: int = 5000,
              eval_episodes: int = 10, agent: DDPGAgent | None = None, start_step: int = 0,
              progress: bool = True, tensorboard: Path | None = None,
              perturbation: TrainingPerturbation = TrainingPerturbation(),
              actor_publisher: ActorPublisher | None = None, device: torch.device = torch.device("cpu")) -> RunResult:
    record = RunRecord(out, "gym", env_id, seed, config, tensorboard,
                       resumed_at=start_step if agent is not None else None, steps_asked=steps,
                       training_perturbation=perturbation.to_dict(), device=str(device))
    run = GymRun(env_id, steps, config, out, seed, agent, start_step, record, perturbation, actor_publisher, device)
    obs, _ = run.env.reset(seed=seed)
    run.agent.reset_noise()
    train_wall, row, done, interrupted = 0.0, None, start_step, False
    bar = tqdm(total=steps, initial=start_step, disable=not progress, unit="step", dynamic_ncols=True)
    tick = time.perf_counter()
    try:
        for step in range(start_step, steps):
            obs = run.step(step, obs)
            done = step + 1
            bar.update(1)
            if done % eval_every == 0 or done == steps:
                train_wall += time.perf_counter() - tick  # evaluation time is not training time
                row = _evaluated(run, bar, done, eval_episodes, train_wall, done - start_step)
                tick = time.perf_counter()
    except KeyboardInterrupt:  # Ctrl-C: what was learnt is evaluated and saved, so --resume goes on from it
        interrupted = True
        tqdm.write(f"interrupted after step {done}: evaluating and saving")
        if row is None or row["step"] != done:
            train_wall += time.perf_counter() - tick
            row = _evaluated(run, bar, done, eval_episodes, train_wall, done - start_step)
    bar.close()
    run.close()
    record.close()
    return RunResult(row["eval_return_mean"], row["eval_return_std"], row["step"] - start_step, train_wall,
                     row["steps_per_s"], interrupted)


def _evaluated(run: GymRun, bar, step: int, eval_episodes: int, train_wall: float, done_steps: int) -> dict:
    """run.evaluate_and_save, shown on the progress bar and printed."""
    row = run.evaluate_and_save(step, eval_episodes, train_wall, done_steps)
    bar.set_postfix(eval=f"{row['eval_return_mean']:.1f}", sps=row["steps_per_s"])
    tqdm.write(f"step {step:>8d}  eval return {row['eval_return_mean']:9.2f} +- "
               f"{row['eval_return_std']:7.2f}  ({row['steps_per_s']:.0f} steps/s)")
    return row
