"""The DDPG building blocks: networks, replay, noise, update step."""

import copy

import numpy as np
import pytest
import torch
from torch import nn

from ddpg_ros.agent import DDPGAgent
from ddpg_ros.config import make_config
from ddpg_ros.networks import Actor, Critic, perturbable_parameters
from ddpg_ros.noise import GaussianNoise, NoNoise, OrnsteinUhlenbeckNoise, ParameterNoise, make_noise
from ddpg_ros.replay import ReplayBuffer, ReplaySample


def test_paper_preset_is_lillicrap_section_7():
    c = make_config("paper")
    assert c.network.hidden == (400, 300) and c.network.batch_norm and c.network.critic_action_layer == 1
    assert (c.actor_lr, c.critic_lr, c.critic_weight_decay, c.tau, c.batch_size) == (1e-4, 1e-3, 1e-2, 1e-3, 64)
    assert c.noise == "ou" and c.noise_sigma == 0.2 and c.ou_theta == 0.15
    critic = Critic(3, 2, c.network)
    # The action joins at the second layer: its input is 400 state features + 2 actions.
    assert critic.after[0][0].in_features == 402
    assert any(isinstance(m, nn.BatchNorm1d) for m in critic.before.modules())
    assert not any(isinstance(m, nn.BatchNorm1d) for m in critic.after.modules())
    actor = Actor(3, 2, c.network)
    assert sum(isinstance(m, nn.BatchNorm1d) for m in actor.modules()) == 3  # input + 2 hidden
    final = [m for m in actor.modules() if isinstance(m, nn.Linear)][-1]
    assert final.weight.abs().max() <= 3e-3 and critic.head.weight.abs().max() <= 3e-3


def test_modern_preset_has_no_batch_norm_and_param_noise_brings_layer_norm():
    modern = make_config("modern")
    assert modern.network.hidden == (256, 256) and not modern.network.batch_norm
    # Final layers keep torch's fan-in init, as CleanRL and SB3 do: +-1/sqrt(256), not +-3e-3.
    head = Critic(3, 1, modern.network).head
    assert 3e-3 < head.weight.abs().max() <= 1 / 16
    actor = Actor(3, 1, make_config("modern", noise="param").network)
    assert any(isinstance(m, nn.LayerNorm) for m in actor.modules())
    assert all(p.dim() in (1, 2) for p in perturbable_parameters(actor))
    assert len(perturbable_parameters(actor)) == 6  # 3 linear layers, weight + bias


def test_bad_preset_and_noise_are_refused():
    with pytest.raises(ValueError, match="unknown preset"):
        make_config("fancy")
    with pytest.raises(ValueError, match="unknown noise"):
        make_config("modern", noise="pink")


def test_replay_wraps_and_samples_only_stored_transitions():
    buf = ReplayBuffer(obs_dim=2, act_dim=1, capacity=5, batch_size=64, seed=0)
    for i in range(7):
        buf.add([i, i], [i / 10], float(i), [i + 1, i + 1], i == 6)
    assert len(buf) == 5 and buf.position == 2
    obs, act, rew, nxt, term = buf.sample()
    assert obs.shape == (64, 2) and act.shape == (64, 1) and rew.shape == (64,)
    # Transitions 0 and 1 were overwritten by 5 and 6.
    assert set(rew.tolist()) <= {2.0, 3.0, 4.0, 5.0, 6.0} and len(set(rew.tolist())) >= 4
    assert torch.equal(nxt, obs + 1) and torch.allclose(act[:, 0], rew / 10)
    assert torch.equal(term, (rew == 6.0).float())


def test_replay_add_batch_matches_add():
    a = ReplayBuffer(1, 1, 4, 8)
    b = ReplayBuffer(1, 1, 4, 8)
    data = [np.arange(6.0)[:, None], np.arange(6.0)[:, None], np.arange(6.0), np.arange(6.0)[:, None] + 1,
            np.zeros(6)]
    for row in zip(*data):
        a.add(*row)
    b.add_batch(*data)
    assert torch.equal(a.obs, b.obs) and torch.equal(a.rewards, b.rewards)
    assert (a.position, a.size) == (b.position, b.size)


def test_empty_replay_refuses_to_sample():
    with pytest.raises(RuntimeError, match="empty"):
        ReplayBuffer(1, 1, 4, 2).sample()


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


def _filled_replay(agent, n=512, seed=0):
    rng = np.random.default_rng(seed)
    buf = ReplayBuffer(agent.obs_dim, agent.act_dim, n, agent.config.batch_size, seed=seed)
    for _ in range(n):
        buf.add(rng.standard_normal(agent.obs_dim), rng.uniform(-1, 1, agent.act_dim), 1.0,
                rng.standard_normal(agent.obs_dim), False)
    return buf


@pytest.mark.parametrize("preset", ["modern", "paper"])
def test_soft_update_moves_targets_by_tau(preset):
    config = make_config(preset, tau=0.25)
    agent = DDPGAgent(3, 2, config, seed=0)
    buf = _filled_replay(agent)
    before = [p.clone() for p in agent.actor_target.parameters()]
    agent.update(buf.sample())
    for old, new, online in zip(before, agent.actor_target.parameters(), agent.actor.parameters()):
        assert torch.allclose(new, old + 0.25 * (online - old), atol=1e-6)


def test_critic_learns_the_bellman_fixed_point():
    # Constant reward 1, never terminated, gamma 0.5: Q converges to 1 / (1 - 0.5) = 2.
    config = make_config("modern", gamma=0.5, tau=0.05, critic_lr=1e-3, batch_size=64)
    agent = DDPGAgent(3, 1, config, seed=0)
    buf = _filled_replay(agent)
    for _ in range(1500):
        agent.update(buf.sample())
    obs, act, *_ = buf.sample()
    with torch.no_grad():
        assert agent.critic(obs, act).mean().item() == pytest.approx(2.0, abs=0.15)


def test_actor_climbs_the_critic():
    # Reward = -(a - 0.5)^2 with gamma 0: the actor must learn a = 0.5 everywhere.
    config = make_config("modern", gamma=0.0, actor_lr=1e-3, critic_lr=1e-3, batch_size=128)
    agent = DDPGAgent(2, 1, config, seed=0)
    rng = np.random.default_rng(0)
    buf = ReplayBuffer(2, 1, 4096, 128, seed=0)
    for _ in range(4096):
        a = rng.uniform(-1, 1, 1)
        buf.add(rng.standard_normal(2), a, float(-(a[0] - 0.5) ** 2), rng.standard_normal(2), True)
    for _ in range(1500):
        agent.update(buf.sample())
    actions = [agent.act(rng.standard_normal(2), explore=False)[0] for _ in range(20)]
    assert np.mean(actions) == pytest.approx(0.5, abs=0.1)


def _reference_update(nets, opts, batch, gamma, tau):
    """Algorithm 1's update written plainly, as Stable-Baselines3 and CleanRL do: ordinary
    backward passes, unfused Adam, and targets moved parameter by parameter."""
    actor, critic, actor_target, critic_target = nets
    obs, action, reward, next_obs, terminated = batch
    with torch.no_grad():
        target_q = reward + gamma * (1 - terminated) * critic_target(next_obs, actor_target(next_obs))
    critic_loss = torch.nn.functional.mse_loss(critic(obs, action), target_q)
    opts[1].zero_grad()
    critic_loss.backward()
    opts[1].step()
    actor_loss = -critic(obs, actor(obs)).mean()
    opts[0].zero_grad()
    actor_loss.backward()
    opts[0].step()
    with torch.no_grad():
        for online, target in ((actor, actor_target), (critic, critic_target)):
            for p, t in zip(online.parameters(), target.parameters()):
                t.mul_(1 - tau).add_(p, alpha=tau)


def test_fused_update_equals_the_plain_algorithm():
    # The hot-path tricks (fused Adam, autograd.grad for the actor, one _foreach_lerp_)
    # must not change the mathematics: same weights after the same batches, to rounding.
    agent = DDPGAgent(5, 2, make_config("modern", critic_weight_decay=0.0), seed=0)
    nets = [copy.deepcopy(m) for m in (agent.actor, agent.critic, agent.actor_target, agent.critic_target)]
    opts = [torch.optim.Adam(nets[0].parameters(), lr=agent.config.actor_lr),
            torch.optim.Adam(nets[1].parameters(), lr=agent.config.critic_lr)]
    buf = _filled_replay(agent)
    for _ in range(10):
        batch = ReplaySample(*(t.clone() for t in buf.sample()))
        agent.update(batch)
        _reference_update(nets, opts, batch, agent.config.gamma, agent.config.tau)
    ours = [agent.actor, agent.critic, agent.actor_target, agent.critic_target]
    for mine, reference in zip(ours, nets):
        for p, q in zip(mine.parameters(), reference.parameters()):
            torch.testing.assert_close(p, q, atol=1e-6, rtol=1e-5)
    # ...and the comparison is not vacuous: the weights did move.
    assert not torch.allclose(next(agent.actor.parameters()), next(DDPGAgent(5, 2, agent.config, 0).actor.parameters()))


def test_action_scaler_maps_the_agents_range_onto_the_bounds_and_back():
    from ddpg_ros.envs import ActionScaler

    scaler = ActionScaler([-2.0, 0.0], [2.0, 10.0])  # Pendulum's +-2 and an asymmetric [0, 10]
    np.testing.assert_allclose(scaler.to_env(np.array([-1.0, -1.0])), [-2.0, 0.0])
    np.testing.assert_allclose(scaler.to_env(np.array([1.0, 0.0])), [2.0, 5.0])
    np.testing.assert_allclose(scaler.to_env(np.array([3.0, -7.0])), [2.0, 0.0])  # clamped into the bounds
    env_units = np.array([[-1.5, 2.5], [0.5, 9.0]])
    np.testing.assert_allclose(scaler.to_normalised(env_units), [[-0.75, -0.5], [0.25, 0.8]])
    np.testing.assert_allclose(scaler.to_env(scaler.to_normalised(env_units[0])), env_units[0])
