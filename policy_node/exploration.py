"""Exploration for data collection: none | gaussian | ou | param (no rclpy).

All noise acts in the actor's normalised action space [-1, 1]^n (as in training), and the
result is clipped back into it before scaling to the env's bounds. Every kind follows
ddpg_ros.ddpg.noise.ExplorationNoise; parameter noise adapts its scale on the most recent
observations, which this keeps in a window (there is no replay buffer here).
"""

from __future__ import annotations

import numpy as np
import torch

from ddpg_ros.ddpg.config import NOISE_KINDS
from ddpg_ros.ddpg.noise import make_noise
from ddpg_ros.ddpg.policy import Policy


class Exploration:
    def __init__(self, kind: str, sigma: float, policy: Policy, seed: int, ou_theta: float = 0.15,
                 adapt_every: int = 50, adapt_window: int = 256):
        if kind not in NOISE_KINDS:
            raise ValueError(f"exploration must be one of {NOISE_KINDS}, got {kind!r}")
        if kind != "none" and not sigma > 0:
            raise ValueError(f"exploration_sigma must be > 0 for {kind!r} exploration, got {sigma}")
        self.kind = kind
        self.policy = policy
        self.episode = None
        # For param noise, sigma is the target action-space distance of the perturbation.
        self.noise = make_noise(kind, policy.meta.act_dim, sigma, np.random.default_rng(seed), actor=policy.actor,
                                generator=torch.Generator().manual_seed(seed), ou_theta=ou_theta)
        self.noise.reset()  # parameter noise: the first perturbation, before the first observation
        self.backend = policy.backend  # parameter noise acts with a perturbed copy, translated alike
        self._window = np.zeros((adapt_window, policy.meta.input_dim), dtype=np.float32)
        self._seen = 0
        self.adapt_every = adapt_every

    @property
    def exploratory(self) -> bool:
        return self.kind != "none"

    def _recent_observations(self) -> torch.Tensor:
        return torch.from_numpy(self._window[:min(self._seen, len(self._window))].copy())

    def __call__(self, obs: np.ndarray, episode: int) -> np.ndarray:
        """The normalised action for `obs` (shape already checked by the caller)."""
        if episode != self.episode:
            self.episode = episode
            self.noise.reset()  # OU state to zero; param noise draws a new perturbation
        self._window[self._seen % len(self._window)] = obs
        self._seen += 1
        if self._seen % self.adapt_every == 0:
            self.noise.adapt(self._recent_observations)
        return self.noise.explore(obs, self.policy.normalised_action)
