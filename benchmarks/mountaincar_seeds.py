"""Is MountainCarContinuous-v0 solved (mean return >= 90 over 100 noise-free episodes) seed after seed?

The paper's "solved" criterion, checked for several seeds with one noise setting.
OU noise with sigma 0.5 gives the temporally correlated pushes that find the goal;
with the paper's 0.2 the car rarely leaves the valley and the policy learns to idle.
Each seed's final return and its best evaluation (the actor kept as best_actor.safetensors):
a run that found the goal can drift off it before its last evaluation.

    python benchmarks/mountaincar_seeds.py --seeds 0 1 2 3 4 --steps 30000
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import torch

from ddpg_ros.ddpg.config import make_config
from ddpg_ros.malloc_tuning import keep_freed_memory
from ddpg_ros.run_files import CURVE_CSV, SUMMARY_JSON
from trainer.gym_loop import train_gym
from trainer.run_options import GymRunOptions

SOLVED = 90.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--steps", type=int, default=30_000)
    parser.add_argument("--eval-every", type=int, default=10_000)
    parser.add_argument("--eval-episodes", type=int, default=100)
    parser.add_argument("--noise", default="ou")
    parser.add_argument("--noise-sigma", type=float, default=0.5)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("runs/mountaincar"))
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    keep_freed_memory()  # as `trainer` does
    config = make_config("modern", noise=args.noise, noise_sigma=args.noise_sigma)

    finals, bests = {}, {}
    for seed in args.seeds:
        out = args.out / f"seed{seed}"
        result = train_gym("MountainCarContinuous-v0", config, out, GymRunOptions(
            steps=args.steps, seed=seed, eval_every=args.eval_every, eval_episodes=args.eval_episodes, progress=False))
        with (out / CURVE_CSV).open() as f:
            curve = [(int(r["step"]), float(r["eval_return_mean"])) for r in csv.DictReader(f)]
        best = json.loads((out / SUMMARY_JSON).read_text())["best"]  # its actor: best_actor.safetensors
        finals[seed], bests[seed] = result.eval_return_mean, (best["return_mean"], best["step"])
        print(f"seed {seed}: " + ", ".join(f"{s}: {m:.1f}" for s, m in curve), flush=True)
    print(f"\n{args.noise} sigma {args.noise_sigma}, {args.steps} steps, {args.eval_episodes} eval episodes")
    print(f"{'seed':>5} {'final':>8} {'best':>8} {'at step':>8}")
    for seed in args.seeds:
        print(f"{seed:>5} {finals[seed]:>8.1f} {bests[seed][0]:>8.1f} {bests[seed][1]:>8}")
    for name, returns in (("final", finals), ("kept best", {s: b[0] for s, b in bests.items()})):
        solved = [s for s, r in returns.items() if r >= SOLVED]
        print(f"solved (>= {SOLVED}) by the {name} actor: {len(solved)} of {len(returns)} seeds")

if __name__ == "__main__":
    main()
