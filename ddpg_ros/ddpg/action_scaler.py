"""The actor's actions in [-1, 1]^n, scaled to an environment's [low, high] and back: the
policy, the trainer's replay and policy_node's commands share one mapping. numpy only, so the
environments (ddpg_ros.envs) use it without importing the algorithm's torch modules."""

from __future__ import annotations

import numpy as np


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
