"""Noise-free evaluation episodes: the returns of a policy on an env, each episode from a fixed seed."""

from __future__ import annotations

from typing import Callable, Iterable

import numpy as np

from ddpg_ros.envs import make_env

# Evaluation during training uses seeds disjoint from training's.
EVAL_SEED_OFFSET = 1_000_000


def run_episode(env, act: Callable[[np.ndarray], np.ndarray], seed: int | None,
                after: Callable | None = None) -> tuple[float, int]:
    """(return, steps) of one episode from `seed`, `act` mapping an observation to an env-unit
    action; `after(env)` is called after the reset and after each step (a clip's frames)."""
    obs, _ = env.reset(seed=seed)
    if after is not None:
        after(env)
    total, steps, done = 0.0, 0, False
    while not done:
        obs, reward, terminated, truncated, _ = env.step(act(obs))
        total, steps, done = total + float(reward), steps + 1, terminated or truncated
        if after is not None:
            after(env)
    return total, steps


def episode_returns(env, act: Callable[[np.ndarray], np.ndarray], seeds: Iterable[int]) -> np.ndarray:
    """The return of one episode per seed, `act` mapping an observation to an env-unit action."""
    return np.asarray([run_episode(env, act, seed)[0] for seed in seeds], dtype=float)


def noise_free(agent, scaler) -> Callable[[np.ndarray], np.ndarray]:
    """The training agent's noise-free action, in the env's units."""
    return lambda obs: scaler.to_env(agent.act(obs, explore=False))


def first_eval_seed(seed: int) -> int:
    """The seed of a run's first evaluation episode (the one `--video` records)."""
    return seed + EVAL_SEED_OFFSET


def evaluate(agent, env, scaler, episodes: int, seed: int) -> np.ndarray:
    """The training agent's noise-free returns on `episodes` evaluation seeds of run `seed`."""
    first = first_eval_seed(seed)
    return episode_returns(env, noise_free(agent, scaler), range(first, first + episodes))


def random_policy_return(env_id: str, episodes: int = 10) -> float:
    """The mean return of uniform random actions on seeds 0.. (the action space seeded 0):
    what 'learned' must beat by a margin, and the floor robustness figures are measured from."""
    env = make_env(env_id)
    env.action_space.seed(0)
    try:
        return float(episode_returns(env, lambda _: env.action_space.sample(), range(episodes)).mean())
    finally:
        env.close()
