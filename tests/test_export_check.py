"""`trainer export`'s check before it writes: onnxruntime against torch on --check-samples random
observations, and a graph whose actions differ by more than 1e-4 is refused, nothing written."""

from __future__ import annotations

import torch

from ddpg_ros.ddpg.checkpoint import PolicyMeta, save_policy
from ddpg_ros.ddpg.config import make_config
from ddpg_ros.ddpg.networks import Actor


def _actor_with_bounds(path, bound: float):
    """An untrained Pendulum-sized actor whose actions span +-`bound`: float32 rounding of the
    two runtimes (about 1e-7 of the range) is 2e-7 at +-2 and about 1e-2 at +-1e5."""
    config = make_config("modern")
    torch.manual_seed(0)
    save_policy(path, Actor(3, 1, config.network), PolicyMeta("Pendulum-v1", 3, 1, [-bound], [bound], config))
    return path


def test_check_samples_sets_how_many_observations_are_compared(tmp_path, trainer):
    done = trainer("export", str(_actor_with_bounds(tmp_path / "actor.safetensors", 2.0)),
                   "--onnx", str(tmp_path / "actor.onnx"), "--check-samples", "7")
    assert done.returncode == 0, done.stderr
    assert "onnxruntime against torch over 7 random observations" in done.stdout
    assert (tmp_path / "actor.onnx").stat().st_size > 0
    refused = trainer("export", str(tmp_path / "actor.safetensors"), "--onnx", str(tmp_path / "x.onnx"),
                      "--check-samples", "0")
    assert refused.returncode == 2  # argparse's usage line, then the error
    assert refused.stderr.endswith("\ntrainer: error: --check-samples must be at least 1\n")
    assert not (tmp_path / "x.onnx").exists()


def test_a_graph_beyond_the_tolerance_is_refused_and_not_written(tmp_path, trainer):
    out = tmp_path / "actor.onnx"
    done = trainer("export", str(_actor_with_bounds(tmp_path / "actor.safetensors", 1e5)), "--onnx", str(out))
    assert done.returncode == 2, done.stdout
    first_line, = done.stderr.splitlines()
    assert first_line.startswith("trainer: error: the ONNX graph's actions differ from the actor's by ")
    difference = float(first_line.split(" by ")[1].split()[0])
    assert difference > 1e-4 and first_line.endswith(f"(at most 0.0001 allowed); {out} not written")
    assert list(tmp_path.iterdir()) == [tmp_path / "actor.safetensors"]
