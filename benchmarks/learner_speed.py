"""The learner against what this CPU can do: matmul peak, our update loop, SB3's, in one run.

For each thread count (1 and 2 by default) it measures, one after the other in this process:
  peak     torch's fp32 and bf16 matmul at a large square shape (the machine's ceiling) and at
           the update's own shape (batch x width x width: what a 256-256 update multiplies);
  ours     the bare update loop of ddpg_ros.ddpg.agent (no environment, a full replay buffer
           of random data) for each preset and env size: updates/s, and GFLOP/s from the
           FLOPs torch's FlopCounterMode counts in one update;
  sb3      Stable-Baselines3's DDPG.train() on the same sizes (net_arch, batch), if installed
           (pip install -e '.[bench]'): the same figures, and ours/sb3;
  --also   ours again, changed: `compile`, the networks through torch.compile (forward and
           backward compiled, the fused optimiser steps as they are), with its first update's
           time; `flat`, every parameter a view into one flat tensor per network and per target
           set: one Adam kernel over one tensor (its gradients concatenated into it) and one lerp
           for all targets, against the lists of tensors the agent steps; `bf16`, --precision bf16.
SB3's update and each variant take turns with ours (taking_turns), and the ratio is theirs.
GFLOP/s is then a fraction of the fp32 matmul peak (the faster of the two shapes) at the same
thread count. The CPU's vector extensions (AVX2, AVX-512, AMX) are printed from /proc/cpuinfo:
bf16 is fast only with the last two.

    .venv/bin/python benchmarks/learner_speed.py [--threads 1 2] [--presets modern paper]
        [--envs HalfCheetah-v5 Pendulum-v1] [--seconds 3] [--also compile flat bf16] [--json docs/benchmarks/learner-speed.json]
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from ddpg_ros.ddpg.agent import DDPGAgent
from ddpg_ros.ddpg.config import make_config
from ddpg_ros.ddpg.optim import FusedAdam
from ddpg_ros.ddpg.replay import ReplayBuffer
from ddpg_ros.envs import env_dims, make_env

VECTOR_FLAGS = ("avx2", "fma", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile")
PEAK_SIZE = 1024  # a square matmul this large runs at the kernel's peak
BUFFER = 10_000


def cpu_vector_flags() -> list[str]:
    try:
        words = set(Path("/proc/cpuinfo").read_text().split())
    except OSError:
        return []
    return [flag for flag in VECTOR_FLAGS if flag in words]


def timed_rate(step, seconds: float, warm_up: int = 20) -> float:
    """Calls of `step` per second, over at least `seconds` after `warm_up` calls."""
    for _ in range(warm_up):
        step()
    calls, start = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds:
        step()
        calls += 1
    return calls / elapsed


def matmul_gflops(m: int, k: int, n: int, dtype: torch.dtype, seconds: float) -> float:
    a, b = torch.randn(m, k, dtype=dtype), torch.randn(k, n, dtype=dtype)
    out = torch.empty(m, n, dtype=dtype)
    return 2 * m * k * n * timed_rate(lambda: torch.mm(a, b, out=out), seconds, warm_up=1) / 1e9


def filled_replay(obs_dim: int, act_dim: int, batch_size: int) -> ReplayBuffer:
    rng = np.random.default_rng(0)
    replay = ReplayBuffer(obs_dim, act_dim, BUFFER, batch_size)
    replay.add_batch(rng.standard_normal((BUFFER, obs_dim)), rng.uniform(-1, 1, (BUFFER, act_dim)),
                     rng.standard_normal(BUFFER), rng.standard_normal((BUFFER, obs_dim)), np.zeros(BUFFER))
    return replay


def counted_flops(step) -> int:
    with FlopCounterMode(display=False) as counter:
        step()
    return counter.get_total_flops()


def bare_update(env_id: str, config, compiled: bool = False, flat: bool = False) -> Callable[[], None]:
    """One update of our agent per call, on a full buffer of random data: the update loop
    with no environment (compare_sb3.py's floor too). `compiled`: the four networks through
    torch.compile (forward and backward; the optimiser steps stay as they are); `flat`: its
    parameters in flat tensors (flatten_agent)."""
    obs_dim, act_dim = env_dims(env_id)
    agent = DDPGAgent(obs_dim, act_dim, config, seed=0)
    if flat:
        flatten_agent(agent)
    if compiled:
        for name in ("actor", "critic", "actor_target", "critic_target"):
            setattr(agent, name, torch.compile(getattr(agent, name), dynamic=False))
    replay = filled_replay(obs_dim, act_dim, config.batch_size)
    return lambda: agent.update(replay.sample())


def flat_view(tensors: list[torch.Tensor]) -> torch.Tensor:
    """One tensor holding `tensors`' values, each of which becomes a view into it."""
    flat = torch.cat([t.detach().reshape(-1) for t in tensors])
    offset = 0
    for t in tensors:
        t.data = flat[offset:offset + t.numel()].view_as(t)
        offset += t.numel()
    return flat


class FlatAdam:
    """FusedAdam over one flat tensor in the agent's place: the gradients of `params` (what the
    agent differentiates by) are concatenated into one buffer and stepped by one kernel."""

    def __init__(self, adam: FusedAdam, flat: torch.Tensor):
        group = adam.optimizer.param_groups[0]
        self.params, self._grads = adam.params, torch.empty_like(flat)
        self._adam = FusedAdam([flat], group["lr"], group["weight_decay"])

    def step(self, grads) -> None:
        torch.cat([g.reshape(-1) for g in grads], out=self._grads)
        self._adam.step([self._grads])


def flatten_agent(agent: DDPGAgent) -> None:
    """The agent's parameters re-homed: online ones in one tensor (actor's, then critic's), targets in
    another of the same layout, so the targets' lerp is one operation and each Adam one kernel."""
    actor, critic = agent.actor_adam.params, agent.critic_adam.params
    online = flat_view(actor + critic)
    agent._online, agent._target = [online], [flat_view(agent._target)]
    actor_numel = sum(p.numel() for p in actor)
    agent.actor_adam = FlatAdam(agent.actor_adam, online[:actor_numel])
    agent.critic_adam = FlatAdam(agent.critic_adam, online[actor_numel:])


VARIANTS = ("compile", "flat", "bf16")  # --also: each our update again, changed as the docstring says
ROUNDS = 5  # two updates compared take turns this often: a neighbour's burst of work slows both alike


def taking_turns(mine: Callable[[], None], other: Callable[[], None], seconds: float) -> tuple[float, float]:
    """(other's updates/s, other's rate / mine): the two take turns for ROUNDS rounds of `seconds` /
    ROUNDS each, and the medians are kept (this 2-vCPU VM's neighbours come and go: one after
    the other, 3 s each, the same ratio ranged 1.06-1.77x)."""
    turns = [(timed_rate(mine, seconds / ROUNDS, warm_up=2), timed_rate(other, seconds / ROUNDS, warm_up=2))
             for _ in range(ROUNDS)]
    return float(np.median([o for _, o in turns])), float(np.median([o / m for m, o in turns]))


def ours(preset: str, env_id: str, seconds: float) -> tuple[dict, Callable[[], None]]:
    """Our update's figures, and the update itself (the baseline of what is compared with it)."""
    config = make_config(preset)
    step = bare_update(env_id, config)
    return ({"updates_per_s": timed_rate(step, seconds), "flops_per_update": counted_flops(step),
             "hidden": list(config.network.hidden), "batch_size": config.batch_size}, step)


def variant(preset: str, env_id: str, name: str, mine: Callable[[], None], seconds: float) -> dict:
    """Variant `name` of our update against ours (`mine`), and its first update's time (the
    compilation of torch.compile)."""
    config = make_config(preset, precision="bf16" if name == "bf16" else "fp32")
    changed = bare_update(env_id, config, compiled=name == "compile", flat=name == "flat")
    started = time.perf_counter()
    changed()
    first_s = time.perf_counter() - started
    rate, ratio = taking_turns(mine, changed, seconds)
    return {"updates_per_s": rate, "over_ours": ratio, "first_update_s": first_s}


def sb3(preset: str, env_id: str, mine: Callable[[], None], seconds: float) -> dict | None:
    """SB3's DDPG.train() at the preset's sizes against ours (`mine`); no batch norm in SB3: the
    paper preset's is ours only."""
    try:
        from stable_baselines3 import DDPG
    except ImportError:
        return None
    config = make_config(preset)
    env = make_env(env_id)
    model = DDPG("MlpPolicy", env, buffer_size=BUFFER, batch_size=config.batch_size, learning_starts=0,
                 policy_kwargs={"net_arch": list(config.network.hidden)}, device="cpu", seed=0, verbose=0)
    rng = np.random.default_rng(0)
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    for _ in range(BUFFER):
        model.replay_buffer.add(rng.standard_normal((1, obs_dim)), rng.standard_normal((1, obs_dim)),
                                rng.uniform(-1, 1, (1, act_dim)), rng.standard_normal(1), np.zeros(1), [{}])
    model._setup_learn(total_timesteps=1)  # the logger train() writes to

    def step():
        model.train(gradient_steps=1, batch_size=config.batch_size)
    rate, ratio = taking_turns(mine, step, seconds)
    return {"updates_per_s": rate, "over_ours": ratio, "flops_per_update": counted_flops(step)}


def measure(threads: int, presets: list[str], envs: list[str], seconds: float, variants: list[str]) -> dict:
    torch.set_num_threads(threads)
    width, batch = 256, 256
    peak = {f"{dtype}_{shape}": matmul_gflops(*dims, getattr(torch, dtype), seconds)
            for dtype in ("float32", "bfloat16")
            for shape, dims in (("square", (PEAK_SIZE,) * 3), ("update", (batch, width, width)))}
    runs = []
    for preset in presets:
        for env_id in envs:
            figures, mine = ours(preset, env_id, seconds)
            row = {"preset": preset, "env": env_id, "ours": figures, "sb3": sb3(preset, env_id, mine, seconds)}
            for name in variants:
                row[f"ours_{name}"] = variant(preset, env_id, name, mine, seconds)
            runs.append(row)
            print_run(threads, row, max(peak["float32_square"], peak["float32_update"]))
    return {"threads": threads, "matmul_gflops": peak, "runs": runs}


def gflops(impl: dict) -> float:
    return impl["updates_per_s"] * impl["flops_per_update"] / 1e9


def print_peak(result: dict) -> None:
    p = result["matmul_gflops"]
    print(f"threads {result['threads']}: matmul GFLOP/s fp32 {p['float32_square']:.1f} (square {PEAK_SIZE}), "
          f"{p['float32_update']:.1f} (256x256x256); bf16 {p['bfloat16_square']:.1f}, {p['bfloat16_update']:.1f}")


def print_run(threads: int, row: dict, peak: float) -> None:
    mine, theirs = row["ours"], row["sb3"]
    line = (f"  {threads}t {row['preset']:<7}{row['env']:<16} ours {mine['updates_per_s']:7.1f} upd/s "
            f"{gflops(mine):6.1f} GFLOP/s ({gflops(mine) / peak:5.1%} of peak, "
            f"{mine['flops_per_update'] / 1e9:.3f} GFLOP/update)")
    if theirs:
        line += (f" | sb3 {theirs['updates_per_s']:7.1f} upd/s {gflops(theirs):6.1f} GFLOP/s"
                 f" | ours/sb3 {1 / theirs['over_ours']:.2f}x")
    for name in VARIANTS:
        if changed := row.get(f"ours_{name}"):
            line += (f" | {name} {changed['updates_per_s']:7.1f} upd/s ({changed['over_ours']:.2f}x ours, "
                     f"first update {changed['first_update_s']:.2f} s)")
    print(line, flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--presets", nargs="+", default=["modern", "paper"])
    parser.add_argument("--envs", nargs="+", default=["HalfCheetah-v5", "Pendulum-v1"])
    parser.add_argument("--seconds", type=float, default=3.0, help="time per measurement")
    parser.add_argument("--also", nargs="+", choices=VARIANTS, default=[],
                        help="our update again: compile (torch.compile'd networks), flat (flat parameter tensors), "
                             "bf16 (--precision bf16)")
    parser.add_argument("--json", type=Path, help="write the figures here")
    args = parser.parse_args()
    flags = cpu_vector_flags()
    print(f"CPU vector extensions: {' '.join(flags) or 'unknown'}; torch {torch.__version__}")
    results = []
    for threads in args.threads:
        results.append(measure(threads, args.presets, args.envs, args.seconds, args.also))
        print_peak(results[-1])
    if args.json:
        args.json.write_text(json.dumps({"cpu_flags": flags, "torch": torch.__version__, "results": results},
                                        indent=1) + "\n")


if __name__ == "__main__":
    main()
