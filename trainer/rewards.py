"""Ready-made rewards for `trainer bags --interface --reward trainer.rewards:half_cheetah`: a
gymnasium MuJoCo env's own reward from the observation `trainer interface` composes. (The
user's own function is loaded and checked by ddpg_ros.reward_function, which says how it is called.)

The ready-made functions read the env's observation layout (`qpos[1:]` then `qvel`, as the
interface file of `trainer interface` composes it). The env computes its forward velocity as
(x after - x before) / dt, and x is not in the observation; the mean of the root's x
velocity at both ends (obs and next_obs) stands in for it, so their rewards equal the env's
up to that difference (tests/test_robot_logs.py measures it).
"""

from __future__ import annotations

import math

import numpy as np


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
