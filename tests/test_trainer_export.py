"""`trainer export --onnx`: the graph gives policy_node's actions, in env units, under onnxruntime."""

from __future__ import annotations

import json

import numpy as np
import onnx
import onnxruntime
import torch

from ddpg_ros.ddpg.checkpoint import PolicyMeta, save_policy
from ddpg_ros.ddpg.config import make_config
from ddpg_ros.ddpg.networks import Actor
from ddpg_ros.ddpg.policy import Policy
from trainer.export import EnvUnitsPolicy, TOLERANCE, largest_difference, onnx_bytes


def _paper_actor(tmp_path, seed=0):
    """A Pendulum-sized paper actor (batch norm) with bounds +-2 and batch-norm statistics far
    from the identity, so a graph that dropped either would give other actions."""
    config = make_config("paper")
    torch.manual_seed(seed)
    actor = Actor(3, 1, config.network)
    with torch.no_grad():
        for m in actor.modules():
            if isinstance(m, torch.nn.BatchNorm1d):
                m.running_mean.uniform_(-1, 1)
                m.running_var.uniform_(0.5, 4)
        last = [m for m in actor.modules() if isinstance(m, torch.nn.Linear)][-1]
        last.weight.mul_(300)  # the paper's +-3e-3 final layer, grown: actions across [-1, 1]
    meta = PolicyMeta("Pendulum-v1", 3, 1, [-2.0], [2.0], config, step=7)
    path = tmp_path / f"actor{seed}.safetensors"
    save_policy(path, actor, meta)
    return path


def test_the_graph_answers_as_policy_node_does(tmp_path, trainer):
    ckpt = _paper_actor(tmp_path)
    done = trainer("export", str(ckpt), "--onnx", str(tmp_path / "actor.onnx"))
    assert done.returncode == 0, done.stderr
    assert "largest difference" in done.stdout
    model = onnx.load(tmp_path / "actor.onnx")
    assert json.loads({p.key: p.value for p in model.metadata_props}["ddpg_ros"])["action_low"] == [-2.0]
    session = onnxruntime.InferenceSession(str(tmp_path / "actor.onnx"), providers=["CPUExecutionProvider"])
    policy = Policy.load(ckpt)  # policy_node's own path: numpy actor and ActionScaler
    observations = np.random.default_rng(1).uniform(-8, 8, (200, 3)).astype(np.float32)
    (graph,) = session.run(["action"], {"observation": observations})
    expected = np.stack([policy(o) for o in observations])
    np.testing.assert_allclose(graph, expected, atol=1e-5)
    assert np.abs(expected).max() > 1.0  # the bounds are in the graph: beyond the actor's [-1, 1]


def test_the_check_sees_a_graph_of_another_actor(tmp_path):
    from ddpg_ros.ddpg.checkpoint import load_policy

    first, meta = load_policy(_paper_actor(tmp_path, seed=0))
    second, _ = load_policy(_paper_actor(tmp_path, seed=1))
    graph = onnx_bytes(EnvUnitsPolicy(first, meta), meta)
    assert largest_difference(graph, EnvUnitsPolicy(first, meta), 3, 100, 0) <= TOLERANCE
    assert largest_difference(graph, EnvUnitsPolicy(second, meta), 3, 100, 0) > TOLERANCE


def test_bad_input_is_one_line_and_writes_nothing(tmp_path, trainer):
    pickled = tmp_path / "actor.pt"
    pickled.write_bytes(b"\x80\x04\x95" + b"\x00" * 64)
    blocked = tmp_path / "a_file"
    blocked.write_text("not a folder")
    cases = [((str(pickled), "--onnx", str(tmp_path / "x.onnx")), "refuses to unpickle"),
             ((str(tmp_path / "missing.safetensors"), "--onnx", str(tmp_path / "x.onnx")), "cannot read checkpoint"),
             ((str(_paper_actor(tmp_path)), "--onnx", str(blocked / "x.onnx")), "cannot write")]
    for args, message in cases:
        done = trainer("export", *args)
        assert done.returncode == 2, done.stderr
        assert message in done.stderr and "Traceback" not in done.stderr
    assert not (tmp_path / "x.onnx").exists()


def test_the_graph_applies_the_observation_statistics(tmp_path):
    config = make_config("modern", network={"normalize_observations": True})
    torch.manual_seed(0)
    actor = Actor(3, 1, config.network)
    with torch.no_grad():
        actor.obs_scale.mean.copy_(torch.tensor([5.0, -3.0, 1.0]))
        actor.obs_scale.std.copy_(torch.tensor([0.1, 4.0, 2.0]))
    path = tmp_path / "actor.safetensors"
    meta = PolicyMeta("Pendulum-v1", 3, 1, [-2.0], [2.0], config)
    save_policy(path, actor, meta)
    policy = Policy.load(path)
    session = onnxruntime.InferenceSession(onnx_bytes(EnvUnitsPolicy(policy.actor, meta), meta))
    obs = np.array([[5.2, -1.0, 0.0]], dtype=np.float32)
    (got,) = session.run(None, {session.get_inputs()[0].name: obs})
    np.testing.assert_allclose(got[0], policy(obs[0]), atol=1e-5)
    unscaled = Actor(3, 1, make_config("modern").network)
    unscaled.load_state_dict({k: v for k, v in actor.state_dict().items() if not k.startswith("obs_scale")})
    with torch.no_grad():
        raw = float(unscaled(torch.as_tensor(obs))[0, 0]) * 2.0  # bounds +-2
    assert abs(raw - float(got[0][0])) > 1e-3  # the statistics changed the answer
