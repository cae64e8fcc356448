"""ddpg_ros.ddpg.config: the presets, and the networks each builds."""

import pytest
from torch import nn

from ddpg_ros.ddpg.config import make_config
from ddpg_ros.ddpg.networks import Actor, Critic, perturbable_parameters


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
