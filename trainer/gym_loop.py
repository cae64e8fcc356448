"""Algorithm 1 of Lillicrap et al. (2015) in-process on a gymnasium environment.

For each step: act with exploration noise, store the transition, sample a batch and
update critic, actor and targets. Every `eval_every` steps: noise-free evaluation
episodes, a learning-curve row, a policy file and a training checkpoint.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ddpg_ros.agent import DDPGAgent
from ddpg_ros.checkpoint import PolicyMeta, save_policy, save_training
from ddpg_ros.config import DDPGConfig
from ddpg_ros.envs import ActionScaler, make_env
from ddpg_ros.noise import ParameterNoise
from ddpg_ros.replay import ReplayBuffer
from trainer.curve import LearningCurve

POLICY_FILE = "actor.safetensors"
TRAINING_FILE = "checkpoint.safetensors"
CURVE_CSV = "learning_curve.csv"
CURVE_PNG = "learning_curve.png"
# Evaluation episodes use seeds disjoint from training's.
EVAL_SEED_OFFSET = 1_000_000


@dataclass
class RunResult:
    eval_return_mean: float
    eval_return_std: float
    steps: int
    train_wall_s: float
    steps_per_s: float


def evaluate(agent: DDPGAgent, env, scaler: ActionScaler, episodes: int, seed: int) -> np.ndarray:
    """Returns of `episodes` noise-free episodes, each from its own fixed seed."""
    returns = np.zeros(episodes)
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + EVAL_SEED_OFFSET + i)
        done = False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(scaler.to_env(agent.act(obs, explore=False)))
            returns[i] += reward
            done = terminated or truncated
    return returns


def policy_meta(env, env_id: str, config: DDPGConfig, step: int, version: int) -> PolicyMeta:
    return PolicyMeta(
        env_id=env_id, obs_dim=env.observation_space.shape[0], act_dim=env.action_space.shape[0],
        action_low=env.action_space.low.tolist(), action_high=env.action_space.high.tolist(),
        config=config, step=step, policy_version=version,
    )


def train_gym(
    env_id: str,
    steps: int,
    config: DDPGConfig,
    out: Path,
    seed: int = 0,
    eval_every: int = 5000,
    eval_episodes: int = 10,
    agent: DDPGAgent | None = None,
    start_step: int = 0,
    progress: bool = True,
) -> RunResult:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    env = make_env(env_id, seed=seed)
    eval_env = make_env(env_id)
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    scaler = ActionScaler(env.action_space.low, env.action_space.high)
    resumed = agent is not None
    agent = agent or DDPGAgent(obs_dim, act_dim, config, seed=seed)
    replay = ReplayBuffer(obs_dim, act_dim, min(config.buffer_size, steps), config.batch_size, seed=seed)
    curve = LearningCurve(out / CURVE_CSV, resume=resumed)
    # A resumed run has a trained actor: it explores with it, never with random actions.
    random_until = start_step if resumed else config.learning_starts
    param_noise = agent.noise if isinstance(agent.noise, ParameterNoise) else None

    obs, _ = env.reset(seed=seed)
    agent.reset_noise()
    episode_return, episodes, recent_returns = 0.0, 0, []
    train_wall, last_row = 0.0, None
    bar = tqdm(total=steps, initial=start_step, disable=not progress, unit="step", dynamic_ncols=True)
    tick = time.perf_counter()
    for step in range(start_step, steps):
        if step < random_until:
            action = agent.rng.uniform(-1.0, 1.0, act_dim)
        else:
            action = agent.act(obs, explore=True)
        next_obs, reward, terminated, truncated, _ = env.step(scaler.to_env(action))
        replay.add(obs, action, reward, next_obs, terminated)
        episode_return += float(reward)
        obs = next_obs
        if terminated or truncated:
            recent_returns = (recent_returns + [episode_return])[-10:]
            episodes += 1
            episode_return = 0.0
            obs, _ = env.reset()
            agent.reset_noise()

        if step >= random_until and len(replay) >= config.batch_size:
            agent.update(replay.sample())
            if param_noise is not None and step % config.param_noise_adapt_every == 0:
                param_noise.adapt(replay.sample()[0])
        bar.update(1)

        if (step + 1) % eval_every == 0 or step + 1 == steps:
            train_wall += time.perf_counter() - tick
            returns = evaluate(agent, eval_env, scaler, eval_episodes, seed)
            done_steps = step + 1 - start_step
            last_row = dict(
                step=step + 1, episodes=episodes,
                eval_return_mean=float(returns.mean()), eval_return_std=float(returns.std()),
                train_return_recent=float(np.mean(recent_returns)) if recent_returns else float("nan"),
                wall_s=round(train_wall, 3), steps_per_s=round(done_steps / max(train_wall, 1e-9), 1),
            )
            curve.append(**last_row)
            curve.plot(out / CURVE_PNG, f"DDPG ({config.preset}, {config.noise} noise) on {env_id}")
            meta = policy_meta(env, env_id, config, step + 1, version=len(curve.rows))
            save_policy(out / POLICY_FILE, agent.actor, meta)
            save_training(out / TRAINING_FILE, agent, meta, {"step": step + 1, "episodes": episodes})
            bar.set_postfix(eval=f"{returns.mean():.1f}", sps=last_row["steps_per_s"])
            tqdm.write(f"step {step + 1:>8d}  eval return {returns.mean():9.2f} +- {returns.std():7.2f}"
                       f"  ({last_row['steps_per_s']:.0f} steps/s)")
            tick = time.perf_counter()
    bar.close()
    env.close()
    eval_env.close()
    return RunResult(last_row["eval_return_mean"], last_row["eval_return_std"], steps - start_step,
                     train_wall, last_row["steps_per_s"])
