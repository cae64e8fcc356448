"""sim_node's env as its parameters make it (no rclpy): the gymnasium env, inside
ddpg_ros.randomization's RandomizedEnv (`randomize`: each episode's model drawn from its seed;
mass_scale, friction_scale, gain_scale: the whole model scaled, live), inside
ddpg_ros.perturbation's PerturbedEnv, which adds obs_noise and inject_delay_ms (and the
randomised episode's delay to it; drops are the loop's: drop_rate drops an answer, not a step of the env)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from ddpg_ros.envs import env_dt, make_env
from ddpg_ros.errors import ConfigError
from ddpg_ros.perturbation import Perturbation, PerturbedEnv
from ddpg_ros.randomization import ModelScale, RandomizedEnv, RandomizeError
from ddpg_ros.task.task_file import read_randomize_file


def make_sim_env(params) -> PerturbedEnv:
    """The env of `params` (SimParameters), seeded, randomised and perturbed; a UserInputError
    (ConfigError, EnvError, TaskError, RandomizeError) if it cannot be."""
    env = make_env(params.env_id, seed=params.seed, max_episode_steps=params.max_episode_steps or None)
    randomization = read_randomize_file(params.randomize) if params.randomize else None
    try:
        randomized = RandomizedEnv(env, randomization, params.seed)  # always: the scales are live
    except RandomizeError as exc:
        env.close()
        raise RandomizeError(f"randomize {params.randomize}: {exc}") from None
    try:
        randomized.set_scale(model_scale_of(params))
    except RandomizeError:
        env.close()
        raise
    return PerturbedEnv(randomized, perturbation_of(params, env_dt(env)), _noise_scale(params, env), params.seed)


def model_scale_of(params) -> ModelScale:
    """The whole-model scales of `params` (mass_scale, friction_scale, gain_scale)."""
    return ModelScale(params.mass_scale, params.friction_scale, params.gain_scale)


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
