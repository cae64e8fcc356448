"""Gymnasium environments, checked for what DDPG needs: Box observations and actions."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from ddpg_ros.errors import UserInputError


class EnvError(UserInputError):
    """An env id that cannot be made or has spaces DDPG cannot act in."""


def make_env(env_id: str, seed: int | None = None, max_episode_steps: int | None = None) -> gym.Env:
    try:
        env = gym.make(env_id, max_episode_steps=max_episode_steps) if max_episode_steps else gym.make(env_id)
    except gym.error.Error as exc:  # NameNotFound, VersionNotFound, DependencyNotInstalled, ...
        raise EnvError(f"cannot make gymnasium env {env_id!r}: {exc}") from exc
    try:
        check_spaces(env)
    except EnvError:
        env.close()
        raise
    if seed is not None:
        env.action_space.seed(seed)
    return env


def check_spaces(env: gym.Env) -> None:
    env_id = env.spec.id if env.spec else type(env).__name__
    if not isinstance(env.action_space, gym.spaces.Box):
        raise EnvError(
            f"{env_id} has a {type(env.action_space).__name__} action space; DDPG needs a continuous Box"
        )
    if not isinstance(env.observation_space, gym.spaces.Box) or len(env.observation_space.shape) != 1:
        raise EnvError(f"{env_id} needs a 1-D Box observation space, has {env.observation_space}")
    if not (np.all(np.isfinite(env.action_space.low)) and np.all(np.isfinite(env.action_space.high))):
        raise EnvError(f"{env_id} has unbounded actions; DDPG's tanh actor needs finite bounds")


class ActionScaler:
    """Maps between the agent's [-1, 1]^n and an environment's [low, high]."""

    def __init__(self, low, high):
        self.low = np.asarray(low, dtype=np.float64)
        self.high = np.asarray(high, dtype=np.float64)
        self._half_range = (self.high - self.low) / 2.0
        self._mid = (self.high + self.low) / 2.0

    def to_env(self, normalised: np.ndarray) -> np.ndarray:
        return self._mid + self._half_range * np.clip(normalised, -1.0, 1.0)

    def to_normalised(self, action: np.ndarray) -> np.ndarray:
        return (np.asarray(action, dtype=np.float64) - self._mid) / self._half_range
