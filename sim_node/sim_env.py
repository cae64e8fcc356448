"""sim_node's env as its parameters make it (no rclpy): the gymnasium env inside
ddpg_ros.perturbation's PerturbedEnv, which adds obs_noise and inject_delay_ms (drops are the
loop's: drop_rate drops an answer, not a step of the env)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from ddpg_ros.envs import env_dt, make_env
from ddpg_ros.errors import ConfigError
from ddpg_ros.perturbation import Perturbation, PerturbedEnv


def make_sim_env(params) -> PerturbedEnv:
    """The env of `params` (SimParameters), seeded and perturbed; ConfigError or EnvError if it cannot be."""
    env = make_env(params.env_id, seed=params.seed, max_episode_steps=params.max_episode_steps or None)
    return PerturbedEnv(env, perturbation_of(params, env_dt(env)), _noise_scale(params, env), params.seed)


def perturbation_of(params, dt: float | None) -> Perturbation:
    """The obs_noise and inject_delay_ms of `params`, for an env of time step `dt` (None: none)."""
    if params.inject_delay_ms > 0 and dt is None:
        raise ConfigError(f"{params.env_id} has no env.dt, so inject_delay_ms has no step to delay within")
    return Perturbation(obs_noise=params.obs_noise, action_delay_ms=params.inject_delay_ms)


def _noise_scale(params, env: gym.Env) -> np.ndarray:
    scale, obs_dim = np.asarray(params.obs_noise_scale, dtype=np.float64), env.observation_space.shape[0]
    if scale.shape not in ((1,), (obs_dim,)):
        raise ConfigError(f"obs_noise_scale must have 1 or {obs_dim} values ({params.env_id}'s observation), "
                          f"got {len(scale)}")
    return np.broadcast_to(scale, (obs_dim,)).copy()
