"""--device: the learner's torch device, checked before anything runs; on the CPU a run is the
run it always was. (This machine has no GPU: the CUDA path runs where torch sees one.)"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from helpers.bags_support import reacher_bag
from ddpg_ros.ddpg.agent import DDPGAgent
from ddpg_ros.ddpg.checkpoint import load_policy
from ddpg_ros.ddpg.config import make_config
from ddpg_ros.ddpg.device import resolve_device
from ddpg_ros.ddpg.replay import ReplayBuffer
from ddpg_ros.errors import UserInputError

HAS_CUDA = torch.cuda.is_available()


def test_auto_is_cuda_where_torch_sees_one_and_the_cpu_otherwise():
    assert resolve_device("auto") == torch.device("cuda" if HAS_CUDA else "cpu")
    assert resolve_device("cpu") == torch.device("cpu")


@pytest.mark.skipif(HAS_CUDA, reason="a CUDA device is there")
def test_cuda_without_a_gpu_is_one_line_naming_the_torch_build():
    with pytest.raises(UserInputError) as refused:
        resolve_device("cuda")
    message = str(refused.value)
    assert "\n" not in message and message.startswith("--device cuda:") and torch.__version__ in message


def test_an_unknown_device_is_refused():
    with pytest.raises(UserInputError, match="give one of auto, cpu, cuda"):
        resolve_device("tpu")


def _updates(device: torch.device | None, steps: int = 20) -> dict[str, torch.Tensor]:
    """The actor's weights after `steps` TD3 updates on `device` (None: the classes' default)."""
    config = make_config("modern", algo="td3", batch_size=32)
    on = {} if device is None else {"device": device}
    agent = DDPGAgent(3, 1, config, seed=4, **on)
    replay = ReplayBuffer(3, 1, 500, config.batch_size, seed=4, **on)
    rng = np.random.default_rng(0)
    for _ in range(200):
        replay.add(rng.normal(size=3), rng.uniform(-1, 1, 1), float(rng.normal()), rng.normal(size=3), False)
    for _ in range(steps):
        agent.update(replay.sample())
    return {k: v.detach().cpu() for k, v in agent.actor.state_dict().items()}


def test_a_cpu_learner_given_the_device_is_the_default_learner():
    """TD3 (its smoothing noise is drawn on the generator the device must not change) on the CPU."""
    default = DDPGAgent(3, 1, make_config("modern"), seed=4)
    assert default.device == torch.device("cpu") and next(default.actor.parameters()).device.type == "cpu"
    explicit, default_weights = _updates(torch.device("cpu")), _updates(None)
    assert all(torch.equal(explicit[k], default_weights[k]) for k in explicit)
    assert not all(torch.equal(explicit[k], _updates(None, steps=0)[k]) for k in explicit)  # 20 updates moved it


@pytest.mark.skipif(not HAS_CUDA, reason="no CUDA device on this machine")
def test_a_cuda_learner_starts_from_the_cpu_weights_and_learns_alike():
    on_gpu, on_cpu = _updates(torch.device("cuda"), steps=0), _updates(torch.device("cpu"), steps=0)
    assert all(torch.equal(on_gpu[k], on_cpu[k]) for k in on_cpu)  # one seed, one initial actor
    trained_gpu, trained_cpu = _updates(torch.device("cuda")), _updates(torch.device("cpu"))
    assert all(torch.allclose(trained_gpu[k], trained_cpu[k], atol=1e-4) for k in trained_cpu)


# --- the command line: trainer gym and trainer bags --device ------------------------------------

TINY_GYM = ["gym", "--env", "Pendulum-v1", "--steps", "300", "--learning-starts", "200", "--hidden", "32", "32",
            "--batch-size", "32", "--eval-every", "300", "--eval-episodes", "1", "--threads", "1", "--no-progress"]
TINY_BAGS = ["--env", "Reacher-v5", "--batch-size", "32", "--hidden", "32", "32", "--algo", "td3",
             "--obs-noise", "0.1", "--threads", "1", "--no-progress"]


def _summary_device(out: Path) -> str:
    return json.loads((out / "summary.json").read_text())["device"]


def _cuda_seen(monkeypatch) -> None:
    """From now on torch says it sees CUDA, as on a GPU machine: there `auto` is cuda, so a run on
    the CPU is one that obeyed --device cpu. (This CPU-only torch cannot move a learner to CUDA:
    a run that ignored --device fails.)"""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)


def test_trainer_gym_on_the_cpu_device_is_the_run_without_the_option(tmp_path, trainer, monkeypatch):
    default, cpu = tmp_path / "default", tmp_path / "cpu"
    result = trainer(*TINY_GYM, "--out", str(default))
    assert result.returncode == 0, result.stderr
    _cuda_seen(monkeypatch)
    result = trainer(*TINY_GYM, "--out", str(cpu), "--device", "cpu")
    assert result.returncode == 0, result.stderr
    assert _summary_device(cpu) == "cpu" and _summary_device(default) == ("cuda" if HAS_CUDA else "cpu")
    if not HAS_CUDA:
        assert (cpu / "actor.safetensors").read_bytes() == (default / "actor.safetensors").read_bytes()
        # ... and the device resolved is the learner's: auto, now cuda, goes to the learner and fails there.
        with pytest.raises(AssertionError, match="Torch not compiled with CUDA enabled"):
            trainer(*TINY_GYM, "--out", str(tmp_path / "auto"))


def test_trainer_bags_resumed_on_the_cpu_device_is_the_run_without_the_option(tmp_path, trainer, monkeypatch):
    """TD3 and batch noise (both drawn on CPU generators) from a bag, resumed with and without
    --device cpu, that one where auto would be cuda (_cuda_seen)."""
    bag = reacher_bag(tmp_path / "bag", episodes=1, length=100)
    first = tmp_path / "first"
    assert trainer("bags", str(bag), "--updates", "20", "--out", str(first), *TINY_BAGS).returncode == 0
    resumed = {}
    for name, device in (("default", []), ("cpu", ["--device", "cpu"])):
        out = tmp_path / name
        shutil.copytree(first, out)
        if device:
            _cuda_seen(monkeypatch)
        result = trainer("bags", str(bag), "--updates", "40", "--resume", str(out / "checkpoint.safetensors"),
                         "--out", str(out), *TINY_BAGS, *device)
        assert result.returncode == 0, result.stderr
        resumed[name] = out
    assert load_policy(resumed["cpu"] / "actor.safetensors")[1].step == 40
    actors = {name: (out / "actor.safetensors").read_bytes() for name, out in resumed.items()}
    if not HAS_CUDA:
        assert actors["cpu"] == actors["default"]
    assert actors["cpu"] != (first / "actor.safetensors").read_bytes()
    assert _summary_device(resumed["cpu"]) == "cpu"


@pytest.mark.skipif(HAS_CUDA, reason="a CUDA device is there")
@pytest.mark.parametrize("command", ["gym", "bags"])
def test_device_cuda_without_a_gpu_is_one_error_line_and_nothing_written(tmp_path, trainer, command):
    bag = reacher_bag(tmp_path / "bag", episodes=1, length=100)
    out = tmp_path / "run"
    args = TINY_GYM if command == "gym" else ["bags", str(bag), "--updates", "20", *TINY_BAGS]
    result = trainer(*args, "--out", str(out), "--device", "cuda")
    assert result.returncode == 2, result.stdout + result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("trainer: error: --device cuda: torch "), result.stderr
    assert not out.exists()
