"""Rewards for `trainer bags --interface`: the user's function, and ready-made ones that give a
gymnasium MuJoCo env's own reward from the observation `trainer interface` composes.

    --reward mypkg.rewards:reach        (an importable module)
    --reward path/to/file.py:reach      (a file)
    --reward trainer.rewards:half_cheetah

A reward function is called as f(obs, action, next_obs) (numpy arrays: the composed
observations, the action in env units) and returns a reward, or (reward, terminated).

The ready-made functions read the env's observation layout (`qpos[1:]` then `qvel`, as the
interface file of `trainer interface` composes it). The env computes its forward velocity as
(x after - x before) / dt, and x is not in the observation; the mean of the root's x
velocity at both ends (obs and next_obs) stands in for it, so their rewards equal the env's
up to that difference (tests/test_robot_logs.py measures it).
"""

from __future__ import annotations

import importlib
import importlib.util
import math
from pathlib import Path
from typing import Callable

import numpy as np

from ddpg_ros.errors import UserInputError

RewardFunction = Callable[[np.ndarray, np.ndarray, np.ndarray], "float | tuple[float, bool]"]


class RewardError(UserInputError):
    pass


def load_reward(spec: str) -> RewardFunction:
    """The function named by MODULE:FUNCTION or path/file.py:FUNCTION (RewardError if it cannot be had)."""
    module_name, sep, function_name = spec.rpartition(":")
    if not sep or not module_name or not function_name:
        raise RewardError(f"--reward {spec!r}: give MODULE:FUNCTION or path/file.py:FUNCTION")
    try:
        if module_name.endswith(".py"):
            path = Path(module_name).expanduser()
            if not path.is_file():
                raise RewardError(f"--reward {spec!r}: no such file {path}")
            loader_spec = importlib.util.spec_from_file_location(path.stem, path)
            module = importlib.util.module_from_spec(loader_spec)
            loader_spec.loader.exec_module(module)
        else:
            module = importlib.import_module(module_name)
    except RewardError:
        raise
    except Exception as exc:  # the user's module: whatever it raises at import is the user's to fix
        raise RewardError(f"--reward {spec!r}: importing {module_name} failed: {type(exc).__name__}: {exc}") from exc
    function = getattr(module, function_name, None)
    if not callable(function):
        raise RewardError(f"--reward {spec!r}: {module_name} has no function {function_name!r}")
    return function


def checked_reward(function: RewardFunction, spec: str):
    """`function` wrapped: (reward, terminated) always, RewardError naming the transition otherwise."""
    def call(index: int, obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray) -> tuple[float, bool]:
        try:
            result = function(obs, action, next_obs)
        except Exception as exc:  # the user's code
            raise RewardError(f"--reward {spec}: raised {type(exc).__name__}: {exc} (transition {index})") from exc
        reward, terminated = result if isinstance(result, tuple) and len(result) == 2 else (result, False)
        value = np.asarray(reward, dtype=np.float64) if _is_number(reward) else None
        if value is None or value.shape != () or not math.isfinite(float(value)):
            raise RewardError(f"--reward {spec}: returned {result!r} for transition {index}; "
                              "a finite number, or (number, terminated), is needed")
        return float(value), bool(terminated)
    return call


def _is_number(value) -> bool:
    try:
        return np.asarray(value, dtype=np.float64).shape == ()
    except (TypeError, ValueError):
        return False


def _forward_velocity(obs: np.ndarray, next_obs: np.ndarray, index: int) -> float:
    return 0.5 * (float(obs[index]) + float(next_obs[index]))


def half_cheetah(obs, action, next_obs) -> float:
    """HalfCheetah-v5: forward velocity - 0.1 * |a|^2 (obs: 8 positions, then rootx velocity)."""
    return _forward_velocity(obs, next_obs, 8) - 0.1 * float(np.sum(np.square(action)))


def _healthy(next_obs, z_range, angle_range, state_range) -> bool:
    z, angle = float(next_obs[0]), float(next_obs[1])
    state = np.asarray(next_obs[1:]) if state_range is not None else None
    return (z_range[0] < z < z_range[1] and angle_range[0] < angle < angle_range[1]
            and (state is None or bool(np.all(np.abs(state) < state_range))))


def hopper(obs, action, next_obs) -> tuple[float, bool]:
    """Hopper-v5: 1 while healthy + forward velocity - 0.001 * |a|^2; terminated when unhealthy."""
    healthy = _healthy(next_obs, (0.7, math.inf), (-0.2, 0.2), 100.0)
    reward = float(healthy) + _forward_velocity(obs, next_obs, 5) - 1e-3 * float(np.sum(np.square(action)))
    return reward, not healthy


def walker2d(obs, action, next_obs) -> tuple[float, bool]:
    """Walker2d-v5: 1 while healthy + forward velocity - 0.001 * |a|^2; terminated when unhealthy."""
    healthy = _healthy(next_obs, (0.8, 2.0), (-1.0, 1.0), None)
    reward = float(healthy) + _forward_velocity(obs, next_obs, 8) - 1e-3 * float(np.sum(np.square(action)))
    return reward, not healthy


def inverted_pendulum(obs, action, next_obs) -> tuple[float, bool]:
    """InvertedPendulum-v5: 1 per step while the pole stands (|angle| <= 0.2); terminated when it falls."""
    fallen = not bool(np.all(np.isfinite(next_obs))) or abs(float(next_obs[1])) > 0.2
    return float(not fallen), fallen
