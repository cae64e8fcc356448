"""Actor inference latency: one observation at a time, numpy views against torch and onnxruntime.

The design's goal: p99 under 50 us for the 256-256 actor on policy_node's single-threaded
path. Both backends of ddpg_ros.ddpg.fast_actor.numpy_forward, and the graph `trainer export
--onnx` writes run under onnxruntime (one thread), run here one after the other on the same
module (an untrained actor, HalfCheetah-v5's sizes by default), in two regimes:
  hot     back-to-back calls: the cost of the arithmetic and the dispatch;
  idle    one call after each --idle-ms of sleep, as in a control loop between observations:
          the caches and the core have cooled down, which is what policy_node's
          `inference_us` on /diagnostics shows in a live loop;
  warmed  the idle regime with an untimed call --warm-lead-ms before each timed one (a
          warm-up on the last observation shortly before the next is due);
  kept warm  the idle regime with untimed calls every --keep-warm-gap-ms all through the idle
          time (what keeping the actor hot would cost: most of a core at 0.1 ms).

    .venv/bin/python benchmarks/actor_latency.py [--presets modern paper] [--calls 20000]
        [--idle-ms 10] [--idle-calls 500] [--warm-lead-ms 1] [--keep-warm-gap-ms 0.1]
        [--obs-dim 17] [--act-dim 6]

Exit status 1 when the numpy backend's hot p99 of the modern preset exceeds --goal-us (50).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from ddpg_ros.ddpg.config import PRESETS, make_config
from ddpg_ros.ddpg.fast_actor import NumpyActor, TorchActor
from ddpg_ros.ddpg.networks import Actor
from ddpg_ros.ros.stats import Samples


def onnxruntime_forward(actor: Actor, obs_dim: int, act_dim: int):
    """The graph `trainer export --onnx` writes for this actor (bounds +-1), under onnxruntime,
    one thread: what a C++ controller would run, called from Python one observation at a time."""
    import onnxruntime

    from ddpg_ros.ddpg.checkpoint import PolicyMeta
    from trainer.export import EnvUnitsPolicy, onnx_bytes

    meta = PolicyMeta("benchmark", obs_dim, act_dim, [-1.0] * act_dim, [1.0] * act_dim, make_config("modern"))
    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = options.inter_op_num_threads = 1
    session = onnxruntime.InferenceSession(onnx_bytes(EnvUnitsPolicy(actor, meta), meta), options,
                                           providers=["CPUExecutionProvider"])
    return lambda obs: session.run(None, {"observation": obs.reshape(1, -1)})[0]


def time_calls(forward, obs: np.ndarray, calls: int, idle_s: float, warm_lead_s: float = 0.0,
               keep_warm_gap_s: float = 0.0) -> dict[str, float]:
    """Latency summary (us) of `calls` timed calls, each after `idle_s` of sleep; with
    `warm_lead_s`, an untimed call that long before each timed one; with `keep_warm_gap_s`,
    untimed calls all through the idle time, that long apart."""
    for _ in range(min(calls, 1000)):  # warm-up: first-call allocations, branch predictors
        forward(obs)
    samples = Samples(calls)  # policy_node's own statistics, so the figures compare
    for _ in range(calls):
        if keep_warm_gap_s:
            due = time.perf_counter() + idle_s
            while time.perf_counter() < due - keep_warm_gap_s:
                forward(obs)
                time.sleep(keep_warm_gap_s)
        elif warm_lead_s:
            time.sleep(idle_s - warm_lead_s)
            forward(obs)
            time.sleep(warm_lead_s)
        elif idle_s:
            time.sleep(idle_s)
        t0 = time.perf_counter_ns()
        forward(obs)
        samples.add(time.perf_counter_ns() - t0)
    return samples.summary(1e-3)  # ns -> us


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--presets", nargs="+", default=["modern", "paper"], choices=sorted(PRESETS))
    parser.add_argument("--calls", type=int, default=20000, help="back-to-back calls per backend")
    parser.add_argument("--idle-ms", type=float, default=10.0, help="sleep before each call of the idle regime")
    parser.add_argument("--idle-calls", type=int, default=500)
    parser.add_argument("--warm-lead-ms", type=float, default=1.0,
                        help="warmed regime: an untimed call this long before each timed one after idle")
    parser.add_argument("--keep-warm-gap-ms", type=float, default=0.1,
                        help="kept-warm regime: untimed calls this far apart all through the idle time")
    parser.add_argument("--obs-dim", type=int, default=17)
    parser.add_argument("--act-dim", type=int, default=6)
    parser.add_argument("--goal-us", type=float, default=50.0)
    return parser.parse_args()


def backends_for(preset: str, args) -> dict:
    """The preset's actor (seed 0) as each backend's forward function; numpy only where it translates."""
    net = make_config(preset).network
    torch.manual_seed(0)
    actor = Actor(args.obs_dim, args.act_dim, net).eval()
    backends = {"torch": TorchActor(actor, args.obs_dim), "numpy": NumpyActor.compile(actor, args.obs_dim),
                "onnxruntime": onnxruntime_forward(actor, args.obs_dim, args.act_dim)}
    if backends["numpy"] is None:
        print(f"{preset}: no numpy translation of this actor; torch only")
        del backends["numpy"]
    print(f"{preset} actor {args.obs_dim}-{'-'.join(map(str, net.hidden))}-{args.act_dim}"
          f" (batch norm: {net.batch_norm}, layer norm: {net.actor_layer_norm})")
    return backends


def time_backend(name: str, forward, obs: np.ndarray, args) -> dict:
    """The four regimes of one backend, printed on one line; the hot one returned."""
    idle_s = args.idle_ms / 1e3
    hot = time_calls(forward, obs, args.calls, 0.0)
    idle = time_calls(forward, obs, args.idle_calls, idle_s)
    warmed = time_calls(forward, obs, args.idle_calls, idle_s, args.warm_lead_ms / 1e3)
    kept = time_calls(forward, obs, args.idle_calls, idle_s, keep_warm_gap_s=args.keep_warm_gap_ms / 1e3)
    print(f"  {name:>11}  hot p50 {hot['p50']:6.1f} us  p99 {hot['p99']:6.1f} us  max {hot['max']:7.1f} us"
          f"   after {args.idle_ms:g} ms idle: p50 {idle['p50']:6.1f} us  p99 {idle['p99']:6.1f} us"
          f"   warmed {args.warm_lead_ms:g} ms before: p50 {warmed['p50']:6.1f} us  p99 {warmed['p99']:6.1f} us"
          f"   kept warm every {args.keep_warm_gap_ms:g} ms: p50 {kept['p50']:6.1f} us  p99 {kept['p99']:6.1f} us")
    return hot


def main() -> int:
    args = parse_args()
    torch.set_num_threads(1)  # policy_node's setting: one thread, no pool wake-ups
    obs = np.random.default_rng(0).standard_normal(args.obs_dim).astype(np.float32)
    numpy_hot_p99 = {}
    for preset in args.presets:
        results = {name: time_backend(name, forward, obs, args) for name, forward in backends_for(preset, args).items()}
        if "numpy" in results:
            numpy_hot_p99[preset] = results["numpy"]["p99"]
            for other in ("torch", "onnxruntime"):
                print(f"  {other} / numpy: p50 {results[other]['p50'] / results['numpy']['p50']:.2f}x,"
                      f" p99 {results[other]['p99'] / results['numpy']['p99']:.2f}x")
    if "modern" in numpy_hot_p99:
        met = numpy_hot_p99["modern"] <= args.goal_us
        print(f"goal: modern actor hot p99 {numpy_hot_p99['modern']:.1f} us {'<=' if met else '>'} {args.goal_us:g} us")
        return 0 if met else 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
