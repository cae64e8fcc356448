"""A trained actor ready to deploy: observation in, bounded action out.

Inference runs on the numpy copy of the actor (ddpg_ros.fast_actor) where it translates
exactly, and on torch with a reused input tensor otherwise.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ddpg_ros.checkpoint import PolicyMeta, load_policy
from ddpg_ros.envs import ActionScaler
from ddpg_ros.fast_actor import NumpyActor


class Policy:
    def __init__(self, actor: torch.nn.Module, meta: PolicyMeta):
        self.actor = actor.eval()
        self.meta = meta
        self.scaler = ActionScaler(meta.action_low, meta.action_high)
        self._obs = torch.zeros((1, meta.obs_dim), dtype=torch.float32)
        self._obs_view = self._obs.numpy()[0]
        self._fast = NumpyActor.compile(self.actor, meta.obs_dim)
        self.backend = "numpy" if self._fast is not None else "torch"

    @classmethod
    def load(cls, path: Path) -> "Policy":
        actor, meta = load_policy(path)
        return cls(actor, meta)

    @torch.inference_mode()
    def normalised_action(self, obs: np.ndarray) -> np.ndarray:
        """The actor's output in [-1, 1]^n."""
        if np.shape(obs) != (self.meta.obs_dim,):
            raise ValueError(
                f"observation has shape {np.shape(obs)}, the actor expects ({self.meta.obs_dim},)"
            )
        if self._fast is not None:
            return self._fast(obs)
        self._obs_view[:] = obs
        return self.actor(self._obs)[0].numpy().astype(np.float64)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """The action in the environment's bounds."""
        return self.scaler.to_env(self.normalised_action(obs))
