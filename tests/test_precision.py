"""--precision bf16: the update's forward passes under bf16 autocast, with float32 weights,
gradients and Adam state; fp32 (the default) is the update as it always was."""

from __future__ import annotations

import contextlib
import json

import numpy as np
import pytest
import torch
from torch import nn

from ddpg_ros.ddpg.agent import DDPGAgent
from ddpg_ros.ddpg.checkpoint import load_training
from ddpg_ros.ddpg.config import DDPGConfig, make_config
from ddpg_ros.ddpg.replay import ReplayBuffer, ReplaySample

from helpers.bags_support import reacher_bag
from test_device import TINY_BAGS, TINY_GYM

SMALL = {"hidden": (32, 32)}  # bf16 matmuls are slow without AMX or AVX-512 BF16 (this CPU has neither)


def _replay(obs_dim: int, act_dim: int, batch_size: int, seed: int = 0) -> ReplayBuffer:
    rng = np.random.default_rng(seed)
    buf = ReplayBuffer(obs_dim, act_dim, 512, batch_size, seed=seed)
    for _ in range(512):
        buf.add(rng.standard_normal(obs_dim), rng.uniform(-1, 1, act_dim), float(rng.standard_normal()),
                rng.standard_normal(obs_dim), False)
    return buf


def _linear_output_dtypes(agent: DDPGAgent, batch: ReplaySample) -> set[torch.dtype]:
    """The dtypes every linear layer of every network produced during one update."""
    seen: set[torch.dtype] = set()
    hooks = [m.register_forward_hook(lambda _m, _i, out: seen.add(out.dtype))
             for net in agent.modules().values() for m in net.modules() if isinstance(m, nn.Linear)]
    agent.update(batch)
    for hook in hooks:
        hook.remove()
    return seen


@pytest.mark.parametrize("algo, bc_alpha, preset", [("ddpg", 0.0, "modern"), ("ddpg", 0.0, "paper"),
                                                   ("td3", 2.5, "modern")])
def test_bf16_multiplies_in_bfloat16_and_keeps_float32_weights_and_adam_state(algo, bc_alpha, preset):
    dtypes = {}
    for precision in ("fp32", "bf16"):
        config = make_config(preset, algo=algo, bc_alpha=bc_alpha, batch_size=32, network=SMALL, precision=precision)
        agent = DDPGAgent(5, 2, config, seed=0)
        buf = _replay(5, 2, 32)
        dtypes[precision] = _linear_output_dtypes(agent, buf.sample())
        agent.update(buf.sample())  # TD3's delayed actor step too
        tensors = [p for net in agent.modules().values() for p in net.parameters()]
        tensors += [t for opt in agent.optimizers().values() for s in opt.state.values()
                    for k, t in s.items() if k != "step"]
        assert {t.dtype for t in tensors} == {torch.float32}, precision
        assert agent.last_critic_loss.dtype == agent.last_actor_loss.dtype == torch.float32
    assert dtypes == {"fp32": {torch.float32}, "bf16": {torch.bfloat16}}


def _trained(precision: str, updates: int = 20) -> tuple[dict, dict]:
    """(initial, trained) actor and critic weights of `updates` DDPG updates on fixed batches."""
    agent = DDPGAgent(5, 2, make_config("modern", batch_size=64, network=SMALL, precision=precision), seed=0)
    initial = {k: v.clone() for k, v in {**agent.actor.state_dict(), **agent.critic.state_dict()}.items()}
    buf = _replay(5, 2, 64)
    for _ in range(updates):
        agent.update(buf.sample())
    return initial, {**agent.actor.state_dict(), **agent.critic.state_dict()}


def test_bf16_moves_the_weights_where_fp32_does_but_not_to_the_same_bits():
    initial, fp32 = _trained("fp32")
    _, bf16 = _trained("bf16")
    for name in initial:
        moved_fp32, moved_bf16 = (fp32[name] - initial[name]).flatten(), (bf16[name] - initial[name]).flatten()
        cosine = torch.nn.functional.cosine_similarity(moved_fp32, moved_bf16, dim=0)
        assert cosine > 0.9, (name, float(cosine))
    assert any(not torch.equal(fp32[name], bf16[name]) for name in initial)  # bf16 rounding did happen


def test_an_unknown_precision_is_refused_and_an_older_config_is_fp32():
    with pytest.raises(ValueError, match="unknown precision 'fp16'"):
        make_config("modern", precision="fp16")
    saved_before_the_option = {k: v for k, v in make_config("modern").to_dict().items() if k != "precision"}
    assert DDPGConfig.from_dict(saved_before_the_option).precision == "fp32"


@contextlib.contextmanager
def linear_output_dtypes():
    """The dtypes every nn.Linear of this process computed in while inside (a global forward hook):
    what a whole in-process trainer run, its updates and its acting, multiplied in."""
    seen: set[torch.dtype] = set()

    def hook(module, _inputs, output):
        if isinstance(module, nn.Linear):
            seen.add(output.dtype)

    handle = torch.nn.modules.module.register_module_forward_hook(hook)
    try:
        yield seen
    finally:
        handle.remove()


def _summary_precision(out) -> str:
    return json.loads((out / "summary.json").read_text())["config"]["precision"]


def _one_error_line(result) -> str:
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stdout + result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("trainer: error: "), result.stderr
    return lines[0]


def test_trainer_gym_precision_bf16_is_used_recorded_and_kept_on_resume(tmp_path, trainer):
    out = tmp_path / "run"
    with linear_output_dtypes() as dtypes:
        first = trainer(*TINY_GYM, "--out", str(out), "--precision", "bf16")
    assert first.returncode == 0, first.stderr
    # The updates multiplied in bf16 (the acting in float32): not only the config says so.
    assert dtypes == {torch.bfloat16, torch.float32}, dtypes
    assert _summary_precision(out) == "bf16"
    longer = [a if a != "300" else "400" for a in TINY_GYM]
    with linear_output_dtypes() as dtypes:
        resumed = trainer(*longer, "--out", str(out), "--resume", str(out / "checkpoint.safetensors"))
    assert resumed.returncode == 0, resumed.stderr
    assert torch.bfloat16 in dtypes  # the resumed updates too
    agent, meta, progress = load_training(out / "checkpoint.safetensors", torch.device("cpu"))
    assert meta.config.precision == agent.config.precision == "bf16" and progress["step"] == 400
    # A --precision the checkpoint did not train in is refused, not dropped, before anything is written.
    checkpoint = (out / "checkpoint.safetensors").read_bytes()
    conflicting = trainer(*[a if a != "300" else "500" for a in TINY_GYM], "--out", str(out),
                          "--resume", str(out / "checkpoint.safetensors"), "--precision", "fp32")
    assert _one_error_line(conflicting) == (f"trainer: error: {out / 'checkpoint.safetensors'} trained with "
                                            "--precision bf16; --resume goes on with it, so leave out --precision fp32")
    assert (out / "checkpoint.safetensors").read_bytes() == checkpoint
    refused = trainer(*TINY_GYM, "--out", str(tmp_path / "other"), "--precision", "fp16")
    assert refused.returncode == 2 and "invalid choice: 'fp16'" in refused.stderr


def test_trainer_bags_precision_bf16_is_used_recorded_and_kept_on_resume(tmp_path, trainer):
    bag = reacher_bag(tmp_path / "bag", episodes=1, length=100)
    runs = {precision: tmp_path / precision for precision in ("fp32", "bf16")}
    seen = {}
    for precision, out in runs.items():
        with linear_output_dtypes() as seen[precision]:
            result = trainer("bags", str(bag), "--updates", "20", "--out", str(out), *TINY_BAGS,
                             *(["--precision", "bf16"] if precision == "bf16" else []))
        assert result.returncode == 0, result.stdout + result.stderr
        assert _summary_precision(out) == precision
    assert torch.bfloat16 in seen["bf16"] and seen["fp32"] == {torch.float32}, seen
    checkpoint = runs["bf16"] / "checkpoint.safetensors"
    conflicting = trainer("bags", str(bag), "--updates", "40", "--out", str(runs["bf16"]), *TINY_BAGS,
                          "--resume", str(checkpoint), "--precision", "fp32")
    assert "trained with --precision bf16; --resume goes on with it" in _one_error_line(conflicting)
    # The checkpoint's own precision, given again, is no conflict: the run goes on in bf16.
    with linear_output_dtypes() as dtypes:
        agreeing = trainer("bags", str(bag), "--updates", "40", "--out", str(runs["bf16"]), *TINY_BAGS,
                           "--resume", str(checkpoint), "--precision", "bf16")
    assert agreeing.returncode == 0, agreeing.stdout + agreeing.stderr
    assert torch.bfloat16 in dtypes
    agent, meta, progress = load_training(checkpoint, torch.device("cpu"))
    assert meta.config.precision == agent.config.precision == "bf16" and progress["update"] == 40
