"""ddpg_ros.ddpg.replay: the ring buffer the agent samples from."""

import numpy as np
import pytest
import torch

from ddpg_ros.ddpg.replay import ReplayBuffer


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
