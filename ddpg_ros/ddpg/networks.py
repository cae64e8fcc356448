"""Actor mu(s) and critic Q(s, a) of DDPG.

Both work in the normalised action space [-1, 1]^n; mapping to the environment's
bounds happens once, in the deployed policy (ddpg_ros.ddpg.policy), so the critic, the
replay buffer and the noise never see environment units.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from ddpg_ros.ddpg.config import NetworkConfig


def _fan_in_init(layer: nn.Linear) -> nn.Linear:
    # Lillicrap et al. section 7: hidden layers uniform in +-1/sqrt(fan_in).
    bound = 1.0 / math.sqrt(layer.in_features)
    nn.init.uniform_(layer.weight, -bound, bound)
    nn.init.uniform_(layer.bias, -bound, bound)
    return layer


def _final_init(layer: nn.Linear, bound: float | None) -> nn.Linear:
    # Small final weights keep initial actions and Q values near zero (the paper's choice).
    if bound is None:
        return _fan_in_init(layer)
    nn.init.uniform_(layer.weight, -bound, bound)
    nn.init.uniform_(layer.bias, -bound, bound)
    return layer


def _norm(kind: str, width: int) -> nn.Module:
    if kind == "batch":
        return nn.BatchNorm1d(width)
    if kind == "layer":
        return nn.LayerNorm(width)
    return nn.Identity()


class ObservationScale(nn.Module):
    """(obs - mean) / std with fixed statistics (buffers: saved and loaded with the network)."""

    def __init__(self, obs_dim: int):
        super().__init__()
        self.register_buffer("mean", torch.zeros(obs_dim))
        self.register_buffer("std", torch.ones(obs_dim))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs - self.mean) / self.std


def _observation_scale(net: NetworkConfig, obs_dim: int) -> nn.Module:
    return ObservationScale(obs_dim) if net.normalize_observations else nn.Identity()


class Actor(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, net: NetworkConfig):
        super().__init__()
        self.obs_dim, self.act_dim = obs_dim, act_dim
        hidden_norm = "layer" if net.actor_layer_norm else ("batch" if net.batch_norm else "none")
        self.obs_scale = _observation_scale(net, obs_dim)
        self.input_norm = _norm("batch" if net.batch_norm else "none", obs_dim)
        layers: list[nn.Module] = []
        width = obs_dim
        for units in net.hidden:
            layers += [_fan_in_init(nn.Linear(width, units)), _norm(hidden_norm, units), nn.ReLU()]
            width = units
        layers += [_final_init(nn.Linear(width, act_dim), net.final_init), nn.Tanh()]
        self.body = nn.Sequential(*layers)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.body(self.input_norm(self.obs_scale(obs)))


class Critic(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, net: NetworkConfig):
        super().__init__()
        if not 0 <= net.critic_action_layer < len(net.hidden):
            raise ValueError(
                f"critic_action_layer {net.critic_action_layer} must index one of {len(net.hidden)} hidden layers"
            )
        self.action_layer = net.critic_action_layer
        self.obs_scale = _observation_scale(net, obs_dim)
        # The paper normalises the state path only: every layer before the action joins.
        self.input_norm = _norm("batch" if net.batch_norm else "none", obs_dim)
        self.before = nn.ModuleList()
        self.after = nn.ModuleList()
        width = obs_dim
        for i, units in enumerate(net.hidden):
            if i == self.action_layer:
                width += act_dim
            linear = _fan_in_init(nn.Linear(width, units))
            if i < self.action_layer:
                norm = _norm("batch" if net.batch_norm else "none", units)
                self.before.append(nn.Sequential(linear, norm, nn.ReLU()))
            else:
                self.after.append(nn.Sequential(linear, nn.ReLU()))
            width = units
        self.head = _final_init(nn.Linear(width, 1), net.final_init)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        h = self.input_norm(self.obs_scale(obs))
        for block in self.before:
            h = block(h)
        h = torch.cat((h, action), dim=-1)
        for block in self.after:
            h = block(h)
        return self.head(h).squeeze(-1)


def perturbable_parameters(actor: Actor) -> list[torch.Tensor]:
    """The weights parameter noise perturbs: linear layers only, never the norms."""
    return [p for m in actor.modules() if isinstance(m, nn.Linear) for p in m.parameters()]
