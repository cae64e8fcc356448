"""Checkpoints load safely, round-trip exactly and are written atomically."""

import dataclasses
import json
import pickle
import re

import numpy as np
import pytest
import torch

from ddpg_ros import atomic
from ddpg_ros.ddpg.agent import DDPGAgent
from ddpg_ros.ddpg.checkpoint import CheckpointError, PolicyMeta, load_policy, load_training, save_policy, save_training
from ddpg_ros.ddpg.config import make_config
from ddpg_ros.ddpg.policy import Policy
from ddpg_ros.ddpg.replay import ReplayBuffer, ReplaySample


def _meta(config, obs_dim=3, act_dim=1):
    return PolicyMeta(env_id="Pendulum-v1", obs_dim=obs_dim, act_dim=act_dim, action_low=[-2.0] * act_dim,
                      action_high=[2.0] * act_dim, config=config, step=10, policy_version=1)


@pytest.fixture(params=["modern", "paper"])
def agent(request):
    return DDPGAgent(3, 1, make_config(request.param), seed=0)


def test_policy_round_trip_gives_identical_actions(tmp_path, agent):
    path = tmp_path / "actor.safetensors"
    save_policy(path, agent.actor, _meta(agent.config))
    policy = Policy.load(path)
    assert policy.meta.env_id == "Pendulum-v1" and policy.meta.config == agent.config
    obs = np.array([0.1, -0.4, 0.7])
    expected = 2.0 * agent.act(obs, explore=False)  # bounds +-2
    assert np.allclose(policy(obs), expected, atol=1e-6)
    with pytest.raises(ValueError, match=r"expects \(3,\)"):
        policy(np.zeros(4))


def test_training_round_trip_continues_identically(tmp_path, agent):
    buf = ReplayBuffer(3, 1, 256, agent.config.batch_size, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(256):
        buf.add(rng.standard_normal(3), rng.uniform(-1, 1, 1), rng.standard_normal(), rng.standard_normal(3), False)
    for _ in range(5):
        agent.update(buf.sample())
    path = tmp_path / "checkpoint.safetensors"
    save_training(path, agent, _meta(agent.config), {"step": 5})
    restored, meta, progress = load_training(path)
    assert progress == {"step": 5} and meta.step == 10
    batch = ReplaySample(*(t.clone() for t in buf.sample()))
    agent.update(batch)
    restored.update(batch)
    for a, b in zip(agent.actor.state_dict().values(), restored.actor.state_dict().values()):
        assert torch.allclose(a.float(), b.float(), atol=1e-6)
    for a, b in zip(agent.critic_target.parameters(), restored.critic_target.parameters()):
        assert torch.allclose(a, b, atol=1e-6)


def test_truncated_file_is_refused(tmp_path, agent):
    path = tmp_path / "actor.safetensors"
    save_policy(path, agent.actor, _meta(agent.config))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="truncated or corrupt"):
        load_policy(path)


def test_pickles_are_refused_without_being_run(tmp_path, agent):
    marker = tmp_path / "pwned"

    class Exploit:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    raw = tmp_path / "raw.pkl"
    raw.write_bytes(pickle.dumps(Exploit()))
    zipped = tmp_path / "actor.pt"
    torch.save({"actor": agent.actor.state_dict(), "x": Exploit()}, zipped)
    for path in (raw, zipped):
        with pytest.raises(CheckpointError, match="refuses to unpickle"):
            load_policy(path)
    assert not marker.exists()


def test_wrong_shapes_are_refused(tmp_path, agent):
    path = tmp_path / "actor.safetensors"
    save_policy(path, agent.actor, _meta(agent.config, obs_dim=5))  # claims 5 inputs, weights have 3
    with pytest.raises(CheckpointError, match="wrong shapes"):
        load_policy(path)


def test_wrong_kind_and_bad_metadata_are_refused(tmp_path, agent):
    path = tmp_path / "actor.safetensors"
    save_policy(path, agent.actor, _meta(agent.config))
    with pytest.raises(CheckpointError, match="expected 'ddpg_ros.training'"):
        load_training(path)
    from safetensors.torch import save_file

    save_file({"w": torch.zeros(2)}, tmp_path / "foreign.safetensors")
    with pytest.raises(CheckpointError, match="not a valid ddpg_ros checkpoint"):
        load_policy(tmp_path / "foreign.safetensors")
    with pytest.raises(CheckpointError, match="cannot read"):
        load_policy(tmp_path / "missing.safetensors")


def _rewrite_metadata(path, edit) -> None:
    """The checkpoint at `path` with its ddpg_ros metadata passed through `edit` (a dict -> str)."""
    import json

    from safetensors import safe_open
    from safetensors.torch import load_file, save_file

    with safe_open(str(path), "pt") as f:
        header = f.metadata()
    (key, text), = header.items()
    save_file(load_file(path), path, metadata={key: edit(json.loads(text))})


@pytest.mark.parametrize("edit, message", [
    (lambda m: json.dumps({**m, "format_version": 2}), "has format version 2, this ddpg_ros reads 1"),
    (lambda m: json.dumps({k: v for k, v in m.items() if k != "format_version"}), "has format version None"),
    (lambda m: json.dumps({k: v for k, v in m.items() if k != "obs_dim"}), "checkpoint metadata is malformed: no 'obs_dim'"),
    (lambda m: json.dumps({**m, "act_dim": "one"}), "act_dim must be an integer in [1, 1024], got 'one'"),
    (lambda m: json.dumps({**m, "action_low": [-2.0, -2.0]}), "action bounds do not have act_dim=1 entries"),
    (lambda m: json.dumps({**m, "config": {"network": "wide"}}), "malformed"),
    (lambda m: "{not json", "truncated or corrupt"),
], ids=["newer-format", "no-format", "no-obs_dim", "act_dim-text", "bounds-length", "config", "not-json"])
def test_other_format_versions_and_malformed_metadata_are_refused(tmp_path, edit, message):
    path = tmp_path / "actor.safetensors"
    save_policy(path, DDPGAgent(3, 1, make_config("modern"), seed=0).actor, _meta(make_config("modern")))
    _rewrite_metadata(path, edit)
    with pytest.raises(CheckpointError, match=re.escape(message)):
        load_policy(path)


def test_failed_write_leaves_the_old_file_and_no_temporary(tmp_path, agent, monkeypatch):
    path = tmp_path / "actor.safetensors"
    save_policy(path, agent.actor, _meta(agent.config))
    before = path.read_bytes()

    def crash(*_):
        raise OSError("disk full")

    monkeypatch.setattr(atomic.os, "replace", crash)
    with torch.no_grad():
        next(agent.actor.parameters()).add_(1.0)
    with pytest.raises(OSError, match="disk full"):
        save_policy(path, agent.actor, _meta(agent.config))
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["actor.safetensors"]


def test_a_header_length_that_starts_like_a_pickle_still_loads(tmp_path):
    # safetensors files start with their header length; every 256th length begins 0x80,
    # as a pickle does. Lengths differing by one byte each cover every first byte.
    config = make_config("modern", network={"hidden": (4,)})
    actor = DDPGAgent(3, 1, config, seed=0).actor
    first_bytes = set()
    for pad in range(256):
        path = tmp_path / f"actor{pad}.safetensors"
        save_policy(path, actor, dataclasses.replace(_meta(config), env_id="E" * (pad + 1)))
        first_bytes.add(path.read_bytes()[0])
        assert load_policy(path)[1].env_id == "E" * (pad + 1)
    assert 0x80 in first_bytes
