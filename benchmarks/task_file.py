"""Does `trainer gym --env examples/cart_pole/task.yaml` learn the repository's own robot?

The example task file (our MJCF cart-pole, its joints, a gyro and the reward in reward.py) trained
seed after seed, each seed's noise-free return beside a uniformly random policy's on the same
task and the best a linear controller reaches (how high "solved" is: 500 is the episode's length).

    python benchmarks/task_file.py --seeds 0 1 2 --steps 20000
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from ddpg_ros.ddpg.config import make_config
from ddpg_ros.envs import make_env
from ddpg_ros.malloc_tuning import keep_freed_memory
from ddpg_ros.run_files import SUMMARY_JSON
from trainer.evaluation import episode_returns, random_policy_return
from trainer.gym_loop import train_gym
from trainer.run_options import GymRunOptions

TASK = Path(__file__).resolve().parents[1] / "examples" / "cart_pole" / "task.yaml"
# Gains on (cart position, pole angle, their velocities) found by hand on 2026-12-17: 499.5 of at
# most 500 over seeds 0-9; what a learnt actor is measured against.
LINEAR_GAINS = np.array([0.3, 3.0, 0.3, 0.5, 0.0, 0.0, 0.0])


def linear_controller_return(task: str, episodes: int) -> float:
    env = make_env(task)
    try:
        return float(episode_returns(env, lambda obs: np.clip([LINEAR_GAINS @ obs], -1, 1), range(episodes)).mean())
    finally:
        env.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default=str(TASK))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--eval-every", type=int, default=5_000)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("runs/task_file"))
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    keep_freed_memory()  # as `trainer` does

    random_return = random_policy_return(args.task, args.eval_episodes)
    rows = []
    for seed in args.seeds:
        out = args.out / f"seed{seed}"
        result = train_gym(args.task, make_config("modern"), out, GymRunOptions(
            steps=args.steps, seed=seed, eval_every=args.eval_every, eval_episodes=args.eval_episodes, progress=False))
        best = json.loads((out / SUMMARY_JSON).read_text())["best"]
        rows.append((seed, result.eval_return_mean, best["return_mean"], best["step"]))
        print(f"seed {seed}: final {result.eval_return_mean:.1f}, best {best['return_mean']:.1f} "
              f"at step {best['step']}", flush=True)
    print(f"\n{Path(args.task).name}, {args.steps} steps, {args.eval_episodes} noise-free episodes per figure")
    print(f"random policy {random_return:.1f}; linear controller {linear_controller_return(args.task, 10):.1f}")
    print(f"{'seed':>5} {'final':>8} {'best':>8} {'at step':>8}")
    for seed, final, best_return, best_step in rows:
        print(f"{seed:>5} {final:>8.1f} {best_return:>8.1f} {best_step:>8}")
    print(f"mean final {np.mean([r[1] for r in rows]):.1f} vs random {random_return:.1f}")


if __name__ == "__main__":
    main()
