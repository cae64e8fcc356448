"""ddpg_ros.ddpg.agent: the update step (DDPG, TD3, TD3+BC) and what it learns."""

import copy

import numpy as np
import pytest
import torch

from ddpg_ros.ddpg.agent import DDPGAgent
from ddpg_ros.ddpg.config import make_config
from ddpg_ros.ddpg.replay import ReplayBuffer, ReplaySample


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


# bf16 (--precision) at 32-32 units: its matmuls are slow without AMX or AVX-512 BF16 (this CPU
# has neither); 8 bits of mantissa hold 2.0 to about 0.01.
@pytest.mark.parametrize("precision, network", [("fp32", None), ("bf16", {"hidden": (32, 32)})])
def test_critic_learns_the_bellman_fixed_point(precision, network):
    # Constant reward 1, never terminated, gamma 0.5: Q converges to 1 / (1 - 0.5) = 2.
    config = make_config("modern", gamma=0.5, tau=0.05, critic_lr=1e-3, batch_size=64, precision=precision,
                         network=network)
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


def _reference_update(nets, opts, batch, gamma, tau, bc_alpha=0.0):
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
    pi = actor(obs)
    q = critic(obs, pi)
    actor_loss = -q.mean()
    if bc_alpha:  # TD3+BC, as Fujimoto & Gu's code writes it
        actor_loss = -(bc_alpha / q.abs().mean().detach()) * q.mean() + torch.nn.functional.mse_loss(pi, action)
    opts[0].zero_grad()
    actor_loss.backward()
    opts[0].step()
    with torch.no_grad():
        for online, target in ((actor, actor_target), (critic, critic_target)):
            for p, t in zip(online.parameters(), target.parameters()):
                t.mul_(1 - tau).add_(p, alpha=tau)


@pytest.mark.parametrize("bc_alpha", [0.0, 2.5])
def test_fused_update_equals_the_plain_algorithm(bc_alpha):
    # The hot-path tricks (fused Adam, autograd.grad for the actor, one _foreach_lerp_)
    # must not change the mathematics: same weights after the same batches, to rounding.
    agent = DDPGAgent(5, 2, make_config("modern", critic_weight_decay=0.0, bc_alpha=bc_alpha), seed=0)
    nets = [copy.deepcopy(m) for m in (agent.actor, agent.critic, agent.actor_target, agent.critic_target)]
    opts = [torch.optim.Adam(nets[0].parameters(), lr=agent.config.actor_lr),
            torch.optim.Adam(nets[1].parameters(), lr=agent.config.critic_lr)]
    buf = _filled_replay(agent)
    for _ in range(10):
        batch = ReplaySample(*(t.clone() for t in buf.sample()))
        agent.update(batch)
        _reference_update(nets, opts, batch, agent.config.gamma, agent.config.tau, bc_alpha)
    ours = [agent.actor, agent.critic, agent.actor_target, agent.critic_target]
    for mine, reference in zip(ours, nets):
        for p, q in zip(mine.parameters(), reference.parameters()):
            torch.testing.assert_close(p, q, atol=1e-6, rtol=1e-5)
    # ...and the comparison is not vacuous: the weights did move.
    assert not torch.allclose(next(agent.actor.parameters()), next(DDPGAgent(5, 2, agent.config, 0).actor.parameters()))


def _one_behaviour_dataset(action: float, n: int = 2048) -> ReplayBuffer:
    """Data from one behaviour policy (always `action`): a critic fitted to it knows nothing about
    other actions, and plain DDPG follows wherever its extrapolation points."""
    rng = np.random.default_rng(1)
    buf = ReplayBuffer(2, 1, n, 128, seed=0)
    for _ in range(n):
        buf.add(rng.standard_normal(2), np.array([action]), 10.0, rng.standard_normal(2), True)
    return buf


def test_bc_alpha_keeps_the_actor_at_the_behaviour_policy():
    plain = DDPGAgent(2, 1, make_config("modern", gamma=0.0, actor_lr=1e-3, critic_lr=1e-3), seed=0)
    bc = DDPGAgent(2, 1, make_config("modern", gamma=0.0, actor_lr=1e-3, critic_lr=1e-3, bc_alpha=2.5), seed=0)
    buf = _one_behaviour_dataset(-0.3)
    for _ in range(800):
        batch = buf.sample()
        plain.update(batch)
        bc.update(batch)
    rng = np.random.default_rng(2)
    states = rng.standard_normal((50, 2))
    bc_actions = [bc.act(s, explore=False)[0] for s in states]
    plain_actions = [plain.act(s, explore=False)[0] for s in states]
    # Without the term the actor follows the critic's extrapolation to the bound, away from the
    # data (measured: -1.0 for seeds 0-2); with it, it stays near (-0.57, -0.59, -0.56).
    plain_distance, bc_distance = abs(np.mean(plain_actions) + 0.3), abs(np.mean(bc_actions) + 0.3)
    assert plain_distance > 0.5 and bc_distance < 0.5 * plain_distance, (plain_actions[:3], bc_actions[:3])


def test_td3_has_twin_critics_smooths_targets_and_delays_the_actor(tmp_path):
    from ddpg_ros.ddpg.checkpoint import PolicyMeta, load_training, save_training

    config = make_config("modern", algo="td3", policy_delay=2)
    agent = DDPGAgent(3, 2, config, seed=0)
    assert agent.critic2 is not None and set(agent.modules()) >= {"critic2", "critic2_target"}
    buf = _filled_replay(agent)
    actor_before = [p.clone() for p in agent.actor.parameters()]
    critic2_before = [p.clone() for p in agent.critic2.parameters()]
    agent.update(buf.sample())   # update 0: the actor moves
    moved = [p.clone() for p in agent.actor.parameters()]
    agent.update(buf.sample())   # update 1: only the critics
    assert not all(torch.equal(a, b) for a, b in zip(actor_before, moved))
    assert all(torch.equal(a, b) for a, b in zip(moved, agent.actor.parameters()))
    assert not all(torch.equal(a, b) for a, b in zip(critic2_before, agent.critic2.parameters()))
    meta = PolicyMeta("test", 3, 2, [-1.0, -1.0], [1.0, 1.0], config)
    save_training(tmp_path / "t.safetensors", agent, meta, {"update": 2})
    restored, restored_meta, _ = load_training(tmp_path / "t.safetensors")
    assert restored_meta.config.algo == "td3"
    for a, b in zip(agent.critic2.parameters(), restored.critic2.parameters()):
        torch.testing.assert_close(a, b)
    with pytest.raises(ValueError, match="unknown algorithm"):
        make_config("modern", algo="sac")


def test_observation_statistics_are_part_of_the_saved_actor(tmp_path):
    from ddpg_ros.ddpg.checkpoint import PolicyMeta, save_policy
    from ddpg_ros.ddpg.fast_actor import numpy_forward
    from ddpg_ros.ddpg.policy import Policy

    config = make_config("modern", network={"normalize_observations": True})
    agent = DDPGAgent(3, 1, config, seed=0)
    mean, std = np.array([10.0, -5.0, 0.0]), np.array([2.0, 0.5, 1.0])
    agent.set_observation_statistics(mean, std)
    obs = np.array([12.0, -5.5, 0.3], dtype=np.float32)
    scaled = (obs - mean) / std
    plain = DDPGAgent(3, 1, make_config("modern"), seed=0)  # same weights, no scale
    expected = plain.actor(torch.as_tensor(scaled, dtype=torch.float32)[None]).detach().numpy()[0]
    np.testing.assert_allclose(agent.act(obs, explore=False), expected, atol=1e-6)  # the numpy path
    assert numpy_forward(agent.actor, 3).backend == "numpy"
    path = tmp_path / "actor.safetensors"
    save_policy(path, agent.actor, PolicyMeta("test", 3, 1, [-1.0], [1.0], config))
    np.testing.assert_allclose(Policy.load(path).normalised_action(obs), expected, atol=1e-6)
