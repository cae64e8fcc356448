"""The DDPG agent: networks, target networks, optimisers and the update step; with
config.algo "td3" the TD3 variant (twin critics, target smoothing, delayed actor), and with
config.bc_alpha > 0 the behaviour-cloning term of TD3+BC in the actor's loss.

The update step is the hot path of training. It allocates nothing it can avoid,
reads no value back to the host, takes gradients with autograd.grad (the actor's
without the critic's weight gradients, and no .grad to store or zero), steps each
network with one fused Adam kernel (ddpg_ros.ddpg.optim) and moves all target parameters
in one fused `_foreach_lerp_`. With config.precision "bf16" its forward passes and losses run
under torch.autocast and the gradients are taken outside it, as torch's autocast recipe has it.
"""

from __future__ import annotations

import contextlib
import copy

import numpy as np
import torch
from torch import nn

from ddpg_ros.ddpg.config import DDPGConfig
from ddpg_ros.ddpg.fast_actor import numpy_forward
from ddpg_ros.ddpg.networks import Actor, Critic, ObservationScale
from ddpg_ros.ddpg.noise import make_noise
from ddpg_ros.ddpg.optim import FusedAdam
from ddpg_ros.ddpg.replay import ReplaySample


class DDPGAgent:
    def __init__(self, obs_dim: int, act_dim: int, config: DDPGConfig, seed: int = 0,
                 device: torch.device = torch.device("cpu")):
        """`device`: where the networks and optimisers live (ddpg_ros.ddpg.device); they are made
        on the CPU first, so that one seed gives the same initial weights on every device."""
        torch.manual_seed(seed)
        self.obs_dim, self.act_dim, self.config, self.device = obs_dim, act_dim, config, device
        self.actor = Actor(obs_dim, act_dim, config.network).to(device)
        self.critic = Critic(obs_dim, act_dim, config.network).to(device)
        self.actor_target = copy.deepcopy(self.actor).eval()
        self.critic_target = copy.deepcopy(self.critic).eval()
        self.twin = config.algo == "td3"
        self.critic2 = Critic(obs_dim, act_dim, config.network).to(device) if self.twin else None
        self.critic2_target = copy.deepcopy(self.critic2).eval() if self.twin else None
        critics = [m for m in (self.critic, self.critic2) if m is not None]
        targets = [m for m in (self.actor_target, self.critic_target, self.critic2_target) if m is not None]
        for p in (q for m in targets for q in m.parameters()):
            p.requires_grad_(False)
        self.actor_adam = FusedAdam(self.actor.parameters(), config.actor_lr)
        self.critic_adam = FusedAdam([p for m in critics for p in m.parameters()], config.critic_lr,
                                     config.critic_weight_decay)
        online = [self.actor, *critics]
        self._online = [p for m in online for p in m.parameters()]
        self._target = [p for m in targets for p in m.parameters()]
        # Batch-norm statistics are copied, not averaged: the targets should normalise
        # with today's data statistics, not those of a thousand updates ago.
        self._online_stats = [b for m in online for b in m.buffers()]
        self._target_stats = [b for m in targets for b in m.buffers()]
        self._has_batch_norm = any(isinstance(m, nn.BatchNorm1d) for m in self.actor.modules())
        self.actor.eval()
        self.critic.train()
        self.updates = 0
        self.last_critic_loss = torch.zeros((), device=device)
        self.last_actor_loss = torch.zeros((), device=device)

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
        critic_loss = self._critic_step(batch)
        # TD3 moves the actor and the targets every policy_delay updates only.
        if not self.twin or self.updates % c.policy_delay == 0:
            with self._precision():
                policy_action = self.actor(obs)
                q = self.critic(obs, policy_action).float()  # the loss in fp32 in bf16 runs too
                actor_loss = -q.mean()
                if c.bc_alpha > 0:  # TD3+BC: Q's scale divided out, so alpha weighs the two terms alike
                    lam = c.bc_alpha / q.abs().mean().detach()
                    actor_loss = lam * actor_loss + torch.nn.functional.mse_loss(policy_action, batch.actions)
            self.actor_adam.step(torch.autograd.grad(actor_loss, self.actor_adam.params))
            self.last_actor_loss = actor_loss.detach()
            with torch.no_grad():
                torch._foreach_lerp_(self._target, self._online, c.tau)
        with torch.no_grad():
            if self._has_batch_norm:
                torch._foreach_copy_(self._target_stats, self._online_stats)
                self.actor.eval()
        self.last_critic_loss = critic_loss.detach()
        self.updates += 1

    def _precision(self) -> contextlib.AbstractContextManager:
        """Where the update computes forward: bf16 autocast, or as it is (fp32 adds no context)."""
        if self.config.precision == "bf16":
            return torch.autocast(self.device.type, dtype=torch.bfloat16)
        return contextlib.nullcontext()

    def _critic_step(self, batch: ReplaySample) -> torch.Tensor:
        c = self.config
        with torch.no_grad(), self._precision():
            next_action = self.actor_target(batch.next_obs)
            if self.twin:  # target policy smoothing, and the smaller of the two target critics
                # Drawn on the CPU generator, so that a seed gives the same run on every device.
                noise = torch.randn(next_action.shape, generator=self.noise_generator)
                noise = noise.to(self.device) * c.policy_noise
                next_action = (next_action + noise.clamp(-c.noise_clip, c.noise_clip)).clamp(-1.0, 1.0)
                next_q = torch.minimum(self.critic_target(batch.next_obs, next_action),
                                       self.critic2_target(batch.next_obs, next_action))
            else:
                next_q = self.critic_target(batch.next_obs, next_action)
            target_q = batch.rewards + c.gamma * (1.0 - batch.terminated) * next_q
        with self._precision():
            critic_loss = torch.nn.functional.mse_loss(self.critic(batch.obs, batch.actions), target_q)
            if self.twin:
                critic_loss = critic_loss + torch.nn.functional.mse_loss(self.critic2(batch.obs, batch.actions),
                                                                         target_q)
        self.critic_adam.step(torch.autograd.grad(critic_loss, self.critic_adam.params))
        return critic_loss

    @torch.no_grad()
    def mean_q(self, obs: torch.Tensor) -> float:
        """The critic's mean Q of the actor's own actions in states `obs` (a statistic for logs;
        evaluation mode, so batch norm's running statistics are not moved by it)."""
        modes = self.actor.training, self.critic.training
        self.actor.eval(), self.critic.eval()
        q = float(self.critic(obs, self.actor(obs)).mean())
        self.actor.train(modes[0]), self.critic.train(modes[1])
        return q

    def set_observation_statistics(self, mean: np.ndarray, std: np.ndarray) -> None:
        """The states' mean and std, into every network's ObservationScale (in place: the numpy
        views of the acting path stay valid)."""
        with torch.no_grad():
            for module in self.modules().values():
                scale = getattr(module, "obs_scale", None)
                if isinstance(scale, ObservationScale):
                    scale.mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
                    scale.std.copy_(torch.as_tensor(std, dtype=torch.float32))

    # --- persistence ----------------------------------------------------------------
    def modules(self) -> dict[str, nn.Module]:
        modules = {"actor": self.actor, "critic": self.critic,
                   "actor_target": self.actor_target, "critic_target": self.critic_target}
        if self.twin:
            modules.update(critic2=self.critic2, critic2_target=self.critic2_target)
        return modules

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"actor_opt": self.actor_adam.optimizer, "critic_opt": self.critic_adam.optimizer}
