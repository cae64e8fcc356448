"""The single-observation forward pass: the numpy twin of the actor agrees with torch, also
while it trains, or is not used."""

import numpy as np
import pytest
import torch
from torch import nn

from ddpg_ros.ddpg.agent import DDPGAgent
from ddpg_ros.ddpg.checkpoint import PolicyMeta
from ddpg_ros.ddpg.config import make_config
from ddpg_ros.ddpg.networks import Actor
from ddpg_ros.ddpg.policy import Policy
from ddpg_ros.ddpg.replay import ReplayBuffer


def _policy(config, obs_dim=5, act_dim=2, train_batch_norm=False) -> Policy:
    torch.manual_seed(0)
    actor = Actor(obs_dim, act_dim, config.network)
    if train_batch_norm:  # move the running statistics away from (0, 1)
        actor.train()
        with torch.no_grad():
            for _ in range(20):
                actor(torch.randn(64, obs_dim) * 4 + 2)
    meta = PolicyMeta(env_id="Test-v0", obs_dim=obs_dim, act_dim=act_dim, action_low=[-2.0] * act_dim,
                      action_high=[2.0] * act_dim, config=config, step=0, policy_version=1)
    return Policy(actor, meta)


@pytest.mark.parametrize("preset, noise, batch_norm", [
    ("modern", "gaussian", False), ("paper", "ou", True), ("modern", "param", False),
])
def test_numpy_path_matches_torch(preset, noise, batch_norm):
    policy = _policy(make_config(preset, noise=noise), train_batch_norm=batch_norm)
    assert policy.backend == "numpy"
    obs = np.random.default_rng(1).normal(2.0, 4.0, (50, 5))
    with torch.inference_mode():
        expected = policy.actor(torch.as_tensor(obs, dtype=torch.float32)).numpy()
    got = np.stack([policy.normalised_action(o) for o in obs])
    np.testing.assert_allclose(got, expected, atol=1e-5)
    # Scaled from [-1, 1] into the env's bounds [-2, 2]: low + (a + 1) (high - low) / 2.
    np.testing.assert_allclose(np.stack([policy(o) for o in obs]), -2.0 + (got + 1.0) * 2.0, atol=1e-5)


def test_an_untranslatable_layer_falls_back_to_torch():
    policy = _policy(make_config("modern"))
    policy.actor.body[1] = nn.ELU()  # numpy has no translation for it
    fallback = Policy(policy.actor, policy.meta)
    assert fallback.backend == "torch"
    obs = np.ones(5)
    with torch.inference_mode():
        expected = policy.actor(torch.ones(1, 5))[0].numpy()
    np.testing.assert_allclose(fallback.normalised_action(obs), expected, atol=1e-6)


def test_wrong_observation_shape_is_refused():
    policy = _policy(make_config("modern"))
    with pytest.raises(ValueError, match=r"shape \(4,\), the actor expects \(5,\)"):
        policy.normalised_action(np.zeros(4))


@pytest.mark.parametrize("preset, noise", [("modern", "gaussian"), ("paper", "ou"), ("modern", "param")])
def test_acting_follows_the_weights_as_they_train(preset, noise):
    # The agent acts through numpy views of the actor's memory: each optimiser step, soft
    # update, batch-norm statistic and new perturbation must show in the next action.
    agent = DDPGAgent(5, 2, make_config(preset, noise=noise, batch_size=32), seed=0)
    replay = ReplayBuffer(5, 2, capacity=256, batch_size=32)
    rng = np.random.default_rng(0)
    for _ in range(256):
        replay.add(rng.normal(size=5) * 3, rng.uniform(-1, 1, 2), rng.normal(), rng.normal(size=5) * 3, False)
    obs = rng.normal(size=5) * 3
    before = agent.act(obs, explore=False)
    for _ in range(20):
        agent.update(replay.sample())
    after = agent.act(obs, explore=False)
    with torch.inference_mode():
        expected = agent.actor(torch.as_tensor(obs[None], dtype=torch.float32))[0].numpy()
    assert agent._actor_forward.backend == "numpy"
    assert not np.allclose(after, before, atol=1e-4)
    np.testing.assert_allclose(after, expected, atol=1e-5)
    if noise == "param":
        agent.reset_noise()  # a new perturbation of the trained actor
        with torch.inference_mode():
            perturbed = agent.noise.perturbed(torch.as_tensor(obs[None], dtype=torch.float32))[0].numpy()
        np.testing.assert_allclose(agent.act(obs, explore=True), perturbed, atol=1e-5)
        assert not np.allclose(perturbed, expected, atol=1e-4)
