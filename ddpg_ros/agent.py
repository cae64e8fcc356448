"""The DDPG agent: networks, target networks, optimisers and the update step.

The update step is the hot path of training. It allocates nothing it can avoid,
reads no value back to the host, takes gradients with autograd.grad (the actor's
without the critic's weight gradients, and no .grad to store or zero), steps each
network with one fused Adam kernel (ddpg_ros.optim) and moves all target parameters
in one fused `_foreach_lerp_`.
"""

from __future__ import annotations

import copy

import numpy as np
import torch
from torch import nn

from ddpg_ros.config import DDPGConfig
from ddpg_ros.fast_actor import numpy_forward
from ddpg_ros.networks import Actor, Critic
from ddpg_ros.noise import make_noise
from ddpg_ros.optim import FusedAdam
from ddpg_ros.replay import ReplaySample


class DDPGAgent:
    def __init__(self, obs_dim: int, act_dim: int, config: DDPGConfig, seed: int = 0):
        torch.manual_seed(seed)
        self.obs_dim, self.act_dim, self.config = obs_dim, act_dim, config
        self.actor = Actor(obs_dim, act_dim, config.network)
        self.critic = Critic(obs_dim, act_dim, config.network)
        self.actor_target = copy.deepcopy(self.actor).eval()
        self.critic_target = copy.deepcopy(self.critic).eval()
        for p in (*self.actor_target.parameters(), *self.critic_target.parameters()):
            p.requires_grad_(False)
        self.actor_adam = FusedAdam(self.actor.parameters(), config.actor_lr)
        self.critic_adam = FusedAdam(self.critic.parameters(), config.critic_lr, config.critic_weight_decay)
        self._online = [*self.actor.parameters(), *self.critic.parameters()]
        self._target = [*self.actor_target.parameters(), *self.critic_target.parameters()]
        # Batch-norm statistics are copied, not averaged: the targets should normalise
        # with today's data statistics, not those of a thousand updates ago.
        self._online_stats = [*self.actor.buffers(), *self.critic.buffers()]
        self._target_stats = [*self.actor_target.buffers(), *self.critic_target.buffers()]
        self._has_batch_norm = any(isinstance(m, nn.BatchNorm1d) for m in self.actor.modules())
        self.actor.eval()
        self.critic.train()
        self.updates = 0
        self.last_critic_loss = torch.zeros(())
        self.last_actor_loss = torch.zeros(())

        self.rng = np.random.default_rng(seed)
        self.noise_generator = torch.Generator().manual_seed(seed + 1)
        sigma = config.param_noise_delta if config.noise == "param" else config.noise_sigma
        self.noise = make_noise(config.noise, act_dim, sigma, self.rng, actor=self.actor,
                                generator=self.noise_generator, ou_theta=config.ou_theta)
        # Acting reads the live weights through numpy views: no torch dispatch per step.
        self._actor_forward = numpy_forward(self.actor, obs_dim)

    # --- acting -------------------------------------------------------------------
    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        """An action in [-1, 1]^n for one observation, with exploration noise if asked."""
        if explore:
            return self.noise.explore(obs, self._actor_forward)
        action = self._actor_forward(obs)
        return np.clip(action, -1.0, 1.0, out=action)

    def reset_noise(self) -> None:
        self.noise.reset()

    # --- learning -----------------------------------------------------------------
    def update(self, batch: ReplaySample) -> None:
        c = self.config
        obs = batch.obs
        if self._has_batch_norm:
            self.actor.train()
        with torch.no_grad():
            next_q = self.critic_target(batch.next_obs, self.actor_target(batch.next_obs))
            target_q = batch.rewards + c.gamma * (1.0 - batch.terminated) * next_q

        critic_loss = torch.nn.functional.mse_loss(self.critic(obs, batch.actions), target_q)
        self.critic_adam.step(torch.autograd.grad(critic_loss, self.critic_adam.params))

        actor_loss = -self.critic(obs, self.actor(obs)).mean()
        self.actor_adam.step(torch.autograd.grad(actor_loss, self.actor_adam.params))

        with torch.no_grad():
            torch._foreach_lerp_(self._target, self._online, c.tau)
            if self._has_batch_norm:
                torch._foreach_copy_(self._target_stats, self._online_stats)
                self.actor.eval()
        self.last_critic_loss = critic_loss.detach()
        self.last_actor_loss = actor_loss.detach()
        self.updates += 1

    # --- persistence ----------------------------------------------------------------
    def modules(self) -> dict[str, nn.Module]:
        return {"actor": self.actor, "critic": self.critic,
                "actor_target": self.actor_target, "critic_target": self.critic_target}

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"actor_opt": self.actor_adam.optimizer, "critic_opt": self.critic_adam.optimizer}
