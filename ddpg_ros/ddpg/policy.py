"""A trained actor ready to deploy: observation in, bounded action out.

Inference runs on the numpy twin of the actor (ddpg_ros.ddpg.fast_actor) where it translates
exactly, and on torch otherwise.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ddpg_ros.ddpg.checkpoint import PolicyMeta, load_policy
from ddpg_ros.ddpg.action_scaler import ActionScaler
from ddpg_ros.ddpg.fast_actor import numpy_forward


class Policy:
    def __init__(self, actor: torch.nn.Module, meta: PolicyMeta):
        self.actor = actor.eval()
        self.meta = meta
        self.scaler = ActionScaler(meta.action_low, meta.action_high)
        self._forward = numpy_forward(self.actor, meta.input_dim)
        self.backend = self._forward.backend

    @classmethod
    def load(cls, path: Path) -> "Policy":
        actor, meta = load_policy(path)
        return cls(actor, meta)

    def normalised_action(self, obs: np.ndarray) -> np.ndarray:
        """The actor's output in [-1, 1]^n (`obs` followed by the last action where the actor takes it)."""
        if np.shape(obs) != (self.meta.input_dim,):
            raise ValueError(
                f"observation has shape {np.shape(obs)}, the actor expects ({self.meta.input_dim},)"
            )
        return self._forward(obs)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """The action in the environment's bounds."""
        return self.scaler.to_env(self.normalised_action(obs))
