"""Gymnasium environments, checked for what DDPG needs: Box observations and actions."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING

import gymnasium as gym
import numpy as np

from ddpg_ros.ddpg.action_scaler import ActionScaler
from ddpg_ros.errors import UserInputError
from ddpg_ros.task.task_file import is_task_path

if TYPE_CHECKING:  # mujoco: imported by make_env only for a task file
    from ddpg_ros.task.env import TaskEnv


class EnvError(UserInputError):
    """An env id that cannot be made or has spaces DDPG cannot act in."""


def make_env(env_id: str, seed: int | None = None, max_episode_steps: int | None = None) -> gym.Env:
    """The gymnasium env `env_id`, or the task of a task file (a path ending in .yaml; ddpg_ros.task)."""
    if is_task_path(env_id):
        from ddpg_ros.task.env import make_task_env  # lazy: mujoco takes 0.3 s to import, which ids need not pay

        env = make_task_env(env_id, max_episode_steps)
    else:
        env = _make_gym_env(env_id, max_episode_steps)
    try:
        check_spaces(env)
    except EnvError:
        env.close()
        raise
    if seed is not None:
        env.action_space.seed(seed)
    return env


def env_dims(env_id: str) -> tuple[int, int]:
    """The observation and action sizes of `env_id` (a gymnasium id or a task file)."""
    env = make_env(env_id)
    try:
        return env.observation_space.shape[0], env.action_space.shape[0]
    finally:
        env.close()


def env_dt(env: gym.Env) -> float | None:
    """The env's control period in seconds (`env.unwrapped.dt`: HalfCheetah-v5 0.05 s), or None
    where it has none (MountainCarContinuous-v0). No default stands in for a missing one: a
    made-up period would time a delay or a loop rate silently wrong, so each caller says what
    it does without one (sim_node wants rate_hz, a delay is refused)."""
    dt = getattr(env.unwrapped, "dt", None)
    return float(dt) if dt else None


def _make_gym_env(env_id: str, max_episode_steps: int | None) -> gym.Env:
    try:
        return gym.make(env_id, max_episode_steps=max_episode_steps) if max_episode_steps else gym.make(env_id)
    except gym.error.Error as exc:  # NameNotFound, VersionNotFound, DependencyNotInstalled, ...
        raise EnvError(f"cannot make gymnasium env {env_id!r}: {exc}") from exc


def task_env_of(env: gym.Env) -> TaskEnv | None:
    """The task file's env (ddpg_ros.task.env.TaskEnv) under `env`'s gymnasium wrappers, or None
    for any other env. A TaskEnv exists only once its module is imported, so a gymnasium id's env
    is told apart without importing it (mujoco: 0.3 s)."""
    task_module = sys.modules.get("ddpg_ros.task.env")
    base = env.unwrapped
    return base if task_module is not None and isinstance(base, task_module.TaskEnv) else None


def env_identity(env: gym.Env, env_id: str) -> tuple[str, str]:
    """(env id, task digest) a checkpoint records for `env`, made from `env_id`: a task file's
    absolute path (an actor evaluated from another folder finds it) and digest, or the gymnasium id and ""."""
    task_env = task_env_of(env)
    if task_env is not None:
        return str(task_env.task.path), task_env.digest
    return env_id, ""


def same_env(a: str, b: str) -> bool:
    """Whether two env ids name one env (task files by their resolved path)."""
    if is_task_path(a) and is_task_path(b):
        return Path(a).expanduser().resolve() == Path(b).expanduser().resolve()
    return a == b


def task_change(env: gym.Env, trained_digest: str) -> str:
    """The warning for an actor trained on a task that has changed since ("" when it has not, or no task)."""
    task_env = task_env_of(env)
    return task_change_message(task_env.task.path, trained_digest, task_env.digest) if task_env is not None else ""


def task_change_message(task_path, trained_digest: str, now_digest: str) -> str:
    """What trainer and policy_node warn of when the task at `task_path` no longer has the digest an
    actor was trained with ("" while it does, or when the actor has none)."""
    if not trained_digest or now_digest == trained_digest:
        return ""
    return (f"{task_path} has changed since the actor was trained (task digest then {trained_digest[:16]}, "
            f"now {now_digest[:16]}): the model, task file or reward is not what it learnt")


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


class LastActionInObservation(gym.Wrapper):
    """The observation followed by the last action given to `step`, normalised into [-1, 1]
    (zero at an episode's start): what an actor with `config.last_action_in_observation`
    takes. policy_node composes the same vector from the actions it sends."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        space, act_dim = env.observation_space, env.action_space.shape[0]
        self.scaler = ActionScaler(env.action_space.low, env.action_space.high)
        ones = np.ones(act_dim, dtype=space.dtype)
        self.observation_space = gym.spaces.Box(np.concatenate([space.low, -ones]), np.concatenate([space.high, ones]),
                                                dtype=space.dtype)
        self.last = np.zeros(act_dim)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.last = np.zeros_like(self.last)
        return self._compose(obs), info

    def step(self, action):
        self.last = np.clip(self.scaler.to_normalised(action), -1.0, 1.0)
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._compose(obs), reward, terminated, truncated, info

    def _compose(self, obs: np.ndarray) -> np.ndarray:
        return np.concatenate([obs, self.last]).astype(obs.dtype)


def env_for_actor(env: gym.Env, config) -> gym.Env:
    """`env` as an actor trained with `config` (a DDPGConfig) sees it."""
    return LastActionInObservation(env) if config.last_action_in_observation else env
