"""ddpg_ros.ddpg.noise: action noise (Gaussian, Ornstein-Uhlenbeck) and parameter noise."""

import numpy as np
import pytest
import torch

from ddpg_ros.ddpg.config import make_config
from ddpg_ros.ddpg.networks import Actor
from ddpg_ros.ddpg.noise import GaussianNoise, NoNoise, OrnsteinUhlenbeckNoise, ParameterNoise, make_noise


def test_ou_noise_is_correlated_and_mean_reverting():
    ou = OrnsteinUhlenbeckNoise(1, sigma=0.2, rng=np.random.default_rng(0), theta=0.15)
    xs = np.array([ou()[0] for _ in range(20000)])
    lag1 = np.corrcoef(xs[:-1], xs[1:])[0, 1]
    assert lag1 == pytest.approx(0.85, abs=0.03)  # 1 - theta
    # Stationary std of the discrete process: sigma / sqrt(1 - (1 - theta)^2).
    assert xs.std() == pytest.approx(0.2 / np.sqrt(1 - 0.85**2), rel=0.1)
    ou.reset()
    assert ou.state[0] == 0.0
    gaussian = GaussianNoise(1, 0.3, np.random.default_rng(1))
    white = np.array([gaussian()[0] for _ in range(2000)])
    assert white.std() == pytest.approx(0.3, rel=0.1)


def test_make_noise_builds_each_kind_and_refuses_the_rest():
    rng = np.random.default_rng(0)
    actor = Actor(3, 2, make_config("modern", noise="param").network)
    assert isinstance(make_noise("gaussian", 2, 0.1, rng), GaussianNoise)
    ou = make_noise("ou", 2, 0.2, rng, ou_theta=0.3)
    assert isinstance(ou, OrnsteinUhlenbeckNoise) and ou.theta == 0.3
    param = make_noise("param", 2, 0.2, rng, actor=actor, generator=torch.Generator())
    assert isinstance(param, ParameterNoise) and param.target_delta == 0.2
    assert isinstance(make_noise("none", 2, 0.1, rng), NoNoise)
    with pytest.raises(ValueError, match="needs the actor"):
        make_noise("param", 2, 0.2, rng)
    with pytest.raises(ValueError, match="unknown noise 'brown'"):
        make_noise("brown", 2, 0.1, rng)


def test_parameter_noise_adapts_sigma_towards_target_distance():
    torch.manual_seed(0)  # the actor and observations, independent of the tests run before
    actor = Actor(4, 2, make_config("modern", noise="param").network)
    noise = ParameterNoise(actor, target_delta=0.05, generator=torch.Generator().manual_seed(0), initial_sigma=1.0)
    obs = torch.randn(256, 4)
    first = noise.adapt(lambda: obs)
    assert first > 0.05 and noise.sigma < 1.0  # too far: shrink
    distances = [noise.adapt(lambda: obs) for _ in range(600)]
    # Each adaptation measures one random perturbation: judge the settled median, not one draw.
    assert np.median(distances[-100:]) == pytest.approx(0.05, rel=0.3)
    noise.reset()
    with torch.no_grad():
        assert not torch.allclose(noise.perturbed(obs), actor.eval()(obs))
