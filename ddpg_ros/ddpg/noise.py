"""Exploration noise: action-space (Ornstein-Uhlenbeck, Gaussian) and parameter-space.

All noise lives in the normalised action space [-1, 1]^n, so one sigma means the same
on every environment. Every kind, "none" included, follows `ExplorationNoise`: the agent
and policy_node act through `explore` and never ask which noise they hold.
"""

from __future__ import annotations

import copy
from typing import Callable

import numpy as np
import torch

from ddpg_ros.ddpg.config import NOISE_KINDS
from ddpg_ros.ddpg.fast_actor import numpy_forward
from ddpg_ros.ddpg.networks import Actor, perturbable_parameters

ActFn = Callable[[np.ndarray], np.ndarray]


class ExplorationNoise:
    """The one interface of exploration noise (Stable-Baselines3's ActionNoise, widened so
    that parameter-space noise, which changes the actor rather than its output, fits too)."""

    sigma: float = 0.0  # the scale: of the action noise, or (parameter noise) of the weights' as adapted

    def reset(self) -> None:
        """A new episode begins."""

    def explore(self, obs: np.ndarray, act: ActFn) -> np.ndarray:
        """The exploratory action in [-1, 1]^n for `obs`; `act(obs)` gives the actor's own
        (noise-free) action as a fresh array."""
        action = act(obs)
        return np.clip(action, -1.0, 1.0, out=action)

    def adapt(self, observations: Callable[[], torch.Tensor]) -> float | None:
        """Called every `param_noise_adapt_every` steps. Noise that tunes its scale to how
        the actor behaves asks `observations()` for a batch of recent states; the rest
        ignore it (so asking costs them nothing, not even a replay sample)."""
        return None

    def state_dict(self) -> dict[str, float]:
        """What a training checkpoint must keep for --resume (adapted scales)."""
        return {}

    def load_state_dict(self, state: dict[str, float]) -> None:
        pass


class NoNoise(ExplorationNoise):
    """`--noise none`: the actor's own action."""


class ActionNoise(ExplorationNoise):
    """Noise added to the actor's action, then clipped back into [-1, 1]^n."""

    def __call__(self) -> np.ndarray:
        raise NotImplementedError

    def explore(self, obs: np.ndarray, act: ActFn) -> np.ndarray:
        action = act(obs)
        action += self()
        return np.clip(action, -1.0, 1.0, out=action)


class GaussianNoise(ActionNoise):
    def __init__(self, act_dim: int, sigma: float, rng: np.random.Generator):
        self.act_dim, self.sigma, self.rng = act_dim, sigma, rng

    def __call__(self) -> np.ndarray:
        return self.sigma * self.rng.standard_normal(self.act_dim)


class OrnsteinUhlenbeckNoise(ActionNoise):
    """dx = theta (mu - x) dt + sigma sqrt(dt) dW, temporally correlated (the paper's choice)."""

    def __init__(self, act_dim: int, sigma: float, rng: np.random.Generator, theta: float = 0.15, dt: float = 1.0):
        self.sigma, self.theta, self.dt, self.rng = sigma, theta, dt, rng
        self.state = np.zeros(act_dim)

    def reset(self) -> None:
        self.state[:] = 0.0

    def __call__(self) -> np.ndarray:
        drift = -self.theta * self.state * self.dt
        shock = self.sigma * np.sqrt(self.dt) * self.rng.standard_normal(self.state.shape)
        self.state += drift + shock
        return self.state.copy()


class ParameterNoise(ExplorationNoise):
    """Adaptive parameter-space noise (Plappert et al. 2017).

    Exploration acts with a copy of the actor whose weights carry Gaussian noise,
    redrawn each episode. Each `adapt` moves the scale sigma so that the action
    distance sqrt(E[(mu(s) - mu~(s))^2]) tracks `target_delta`.
    """

    def __init__(self, actor: Actor, target_delta: float, generator: torch.Generator,
                 initial_sigma: float = 0.05, adaptation: float = 1.01):
        self.actor = actor
        self.target_delta = target_delta
        self.sigma = initial_sigma
        self.adaptation = adaptation
        self.generator = generator
        self.perturbed = copy.deepcopy(actor).eval()
        # Acting, one observation at a time: it follows each new perturbation in place.
        self.perturbed_action = numpy_forward(self.perturbed, actor.obs_dim)
        self._probe = copy.deepcopy(actor).eval()

    def _perturb_into(self, target: Actor) -> None:
        with torch.no_grad():
            target.load_state_dict(self.actor.state_dict())
            for p in perturbable_parameters(target):
                p.add_(torch.randn(p.shape, generator=self.generator).to(p.device) * self.sigma)

    def reset(self) -> None:
        """New episode: draw a fresh perturbation of the current actor."""
        self._perturb_into(self.perturbed)

    def explore(self, obs: np.ndarray, act: ActFn) -> np.ndarray:
        return self.perturbed_action(obs)  # tanh output: inside [-1, 1] already

    @torch.no_grad()
    def adapt(self, observations: Callable[[], torch.Tensor]) -> float:
        """Measure one fresh perturbation's action distance on `observations()`, move sigma; the distance."""
        batch = observations()
        self._perturb_into(self._probe)
        was_training = self.actor.training
        self.actor.eval()
        distance = torch.sqrt(torch.mean((self.actor(batch) - self._probe(batch)) ** 2)).item()
        self.actor.train(was_training)
        self.sigma = self.sigma / self.adaptation if distance > self.target_delta else self.sigma * self.adaptation
        return distance

    def state_dict(self) -> dict[str, float]:
        return {"sigma": self.sigma}

    def load_state_dict(self, state: dict[str, float]) -> None:
        if "sigma" in state:
            self.sigma = float(state["sigma"])


def make_noise(kind: str, act_dim: int, sigma: float, rng: np.random.Generator, actor: Actor | None = None,
               generator: torch.Generator | None = None, ou_theta: float = 0.15) -> ExplorationNoise:
    """The exploration noise named `kind` (ou, gaussian, param or none).

    For "param", `sigma` is the target action-space distance of the perturbation of `actor`.
    """
    if kind == "gaussian":
        return GaussianNoise(act_dim, sigma, rng)
    if kind == "ou":
        return OrnsteinUhlenbeckNoise(act_dim, sigma, rng, theta=ou_theta)
    if kind == "param":
        if actor is None or generator is None:
            raise ValueError("parameter noise needs the actor it perturbs and a torch generator")
        return ParameterNoise(actor, sigma, generator)
    if kind == "none":
        return NoNoise()
    raise ValueError(f"unknown noise {kind!r}; choose one of {NOISE_KINDS}")
