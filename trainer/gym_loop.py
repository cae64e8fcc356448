"""Algorithm 1 of Lillicrap et al. (2015) in-process on a gymnasium environment.

For each step: act with exploration noise, store the transition, sample a batch and
update critic, actor and targets. Every `eval_every` steps: noise-free evaluation
episodes (unperturbed), a learning-curve row, a training checkpoint, a policy file, the best actor
(and with --video a clip of it) when the evaluation is the best so far, and summary.json (trainer.outputs); every
`TRAIN_SCALARS_EVERY` steps the losses, mean Q and exploration scale go to TensorBoard.
With a TrainingPerturbation the exploring env is a PerturbedEnv: the actor learns from what
a noisy, delayed loop would show it, and the replay holds those observations. With a
Randomization (a task's `randomize:` or --randomize FILE) the exploring env's model is drawn
anew at each reset (ddpg_ros.randomization); the evaluation env keeps the nominal one.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from tqdm import tqdm

from ddpg_ros.ddpg.agent import DDPGAgent
from ddpg_ros.ddpg.config import DDPGConfig
from ddpg_ros.ddpg.action_scaler import ActionScaler
from ddpg_ros.envs import env_for_actor, make_env
from ddpg_ros.perturbation import PerturbedEnv
from ddpg_ros.randomization import RandomizedEnv
from ddpg_ros.ddpg.replay import ReplayBuffer
from trainer.evaluation import evaluate, first_eval_seed, noise_free
from trainer.interrupts import interrupts_deferred
from trainer.outputs import RunOutputs, policy_meta
from trainer.run_options import GymRunOptions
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


class GymRun:
    """One training run's state: envs, agent, replay, episode tally; its files are `outputs`'."""

    def __init__(self, env_id: str, config: DDPGConfig, options: GymRunOptions, outputs: RunOutputs,
                 agent: DDPGAgent | None = None, start_step: int = 0):
        """`agent`: a resumed one (already on `options.device`, the learner's), else None for a new one."""
        self.env_id, self.config, self.opt, self.outputs = env_id, config, options, outputs
        self.record, self.seed, self.perturbation = outputs.record, options.seed, options.perturbation
        self.env = make_env(env_id, seed=self.seed)
        randomization = options.randomization
        if randomization is not None:  # under PerturbedEnv, which applies the delay it draws
            self.env = RandomizedEnv(self.env, randomization, seed=self.seed)
        if self.perturbation.active or (randomization is not None and randomization.action_delay):
            # noise in units of the running std of what the env shows
            self.env = PerturbedEnv(self.env, self.perturbation, obs_scale=None, seed=self.seed)
        self.env = env_for_actor(self.env, config)
        self.eval_env = env_for_actor(make_env(env_id), config)
        obs_dim, self.act_dim = self.env.observation_space.shape[0], self.env.action_space.shape[0]
        self.scaler = ActionScaler(self.env.action_space.low, self.env.action_space.high)
        resumed = agent is not None
        self.agent = agent or DDPGAgent(obs_dim, self.act_dim, config, seed=self.seed, device=options.device)
        self.replay = ReplayBuffer(obs_dim, self.act_dim, min(config.buffer_size, options.steps), config.batch_size,
                                   seed=self.seed, device=options.device)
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

    def evaluate_and_save(self, step: int, train_wall: float, done_steps: int) -> dict:
        """Noise-free episodes, a curve row (returned), the training checkpoint and the policy file."""
        returns = evaluate(self.agent, self.eval_env, self.scaler, self.opt.eval_episodes, self.seed)
        mean, std, outputs = float(returns.mean()), float(returns.std()), self.outputs
        meta = policy_meta(self.env, self.env_id, self.config, step, version=len(outputs.curve.rows) + 1)
        if outputs.keep_if_best(step, mean, std, self.agent.actor, meta):
            outputs.clip_of_best(step, self.eval_env, noise_free(self.agent, self.scaler), first_eval_seed(self.seed))
        row = outputs.add_curve_row(
            step=step, episodes=self.tally.episodes, eval_return_mean=mean, eval_return_std=std,
            train_return_recent=self.tally.recent_mean(),
            wall_s=round(train_wall, 3), steps_per_s=round(done_steps / max(train_wall, 1e-9), 1),
        )
        outputs.export(self.agent, meta, {
            "step": step, "episodes": self.tally.episodes, "perturbation": self.perturbation.to_dict()})
        self.record.scalars.add(step, {"rollout/ep_rew_mean": row["train_return_recent"], "time/fps": row["steps_per_s"]})
        self.record.write_summary(steps=step, episodes=self.tally.episodes, train_wall_s=row["wall_s"],
                                  steps_per_s=row["steps_per_s"])
        return row

    def close(self) -> None:
        self.env.close()
        self.eval_env.close()


def train_gym(env_id: str, config: DDPGConfig, out: Path, options: GymRunOptions, agent: DDPGAgent | None = None,
              start_step: int = 0, actor_publisher: ActorPublisher | None = None) -> RunResult:
    """`options.steps` steps of Algorithm 1 on `env_id` from `start_step` (`agent`: a resumed one);
    the run's files in `out`, each actor exported also published with `actor_publisher`."""
    steps, eval_every, seed, device = options.steps, options.eval_every, options.seed, options.device
    record = RunRecord(out, "gym", env_id, seed, config, options.tensorboard,
                       resumed_at=start_step if agent is not None else None, steps_asked=steps,
                       training_perturbation=options.perturbation.to_dict(), device=str(device),
                       randomize=None if options.randomization is None else options.randomization.to_dict())
    title = f"DDPG ({config.preset}, {config.noise} noise) on {env_id}"
    outputs = RunOutputs(out, record, title, resume=agent is not None, publisher=actor_publisher,
                         video=options.video, log=tqdm.write)
    run = GymRun(env_id, config, options, outputs, agent, start_step)
    obs, _ = run.env.reset(seed=seed)
    run.agent.reset_noise()
    train_wall, row, done, interrupted = 0.0, None, start_step, False
    bar = tqdm(total=steps, initial=start_step, disable=not options.progress, unit="step", dynamic_ncols=True)
    tick = time.perf_counter()
    try:
        for step in range(start_step, steps):
            with interrupts_deferred():  # a Ctrl-C stops the run between two steps
                obs = run.step(step, obs)
                done = step + 1
                bar.update(1)
                if done % eval_every == 0 or done == steps:
                    train_wall += time.perf_counter() - tick  # evaluation time is not training time
                    row = _evaluated(run, bar, done, train_wall, done - start_step)
                    tick = time.perf_counter()
    except KeyboardInterrupt:  # Ctrl-C: what was learnt is evaluated and saved, so --resume goes on from it
        interrupted = True
        tqdm.write(f"interrupted after step {done}: evaluating and saving")
        if row is None or row["step"] != done:
            train_wall += time.perf_counter() - tick
            row = _evaluated(run, bar, done, train_wall, done - start_step)
    bar.close()
    run.close()
    outputs.close()
    return RunResult(row["eval_return_mean"], row["eval_return_std"], row["step"] - start_step, train_wall,
                     row["steps_per_s"], interrupted)


def _evaluated(run: GymRun, bar, step: int, train_wall: float, done_steps: int) -> dict:
    """run.evaluate_and_save, shown on the progress bar and printed."""
    row = run.evaluate_and_save(step, train_wall, done_steps)
    bar.set_postfix(eval=f"{row['eval_return_mean']:.1f}", sps=row["steps_per_s"])
    tqdm.write(f"step {step:>8d}  eval return {row['eval_return_mean']:9.2f} +- "
               f"{row['eval_return_std']:7.2f}  ({row['steps_per_s']:.0f} steps/s)")
    return row
