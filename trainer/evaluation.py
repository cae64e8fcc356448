"""Noise-free evaluation episodes: the returns of a policy on an env, each episode from a fixed seed."""

from __future__ import annotations

from typing import Callable, Iterable

import numpy as np

from ddpg_ros.envs import make_env

# Evaluation during training uses seeds disjoint from training's.
EVAL_SEED_OFFSET = 1_000_000


def episode_returns(env, act: Callable[[np.ndarray], np.ndarray], seeds: Iterable[int]) -> np.ndarray:
    """The return of one episode per seed, `act` mapping an observation to an env-unit action."""
    returns = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(act(obs))
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    return np.asarray(returns)


def evaluate(agent, env, scaler, episodes: int, seed: int) -> np.ndarray:
    """The training agent's noise-free returns on `episodes` evaluation seeds of run `seed`."""
    first = seed + EVAL_SEED_OFFSET
    return episode_returns(env, lambda obs: scaler.to_env(agent.act(obs, explore=False)),
                           range(first, first + episodes))


def random_policy_return(env_id: str, episodes: int = 10) -> float:
    """The mean return of uniform random actions on seeds 0.. (the action space seeded 0):
    what 'learned' must beat by a margin, and the floor robustness figures are measured from."""
    env = make_env(env_id)
    env.action_space.seed(0)
    try:
        return float(episode_returns(env, lambda _: env.action_space.sample(), range(episodes)).mean())
    finally:
        env.close()
