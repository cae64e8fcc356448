"""How high "learnt" is on the repository's own robot: the example task file's reference returns.

The example task file (our MJCF cart-pole, its joints, a gyro and the reward in reward.py) under a
uniformly random policy and under a hand-tuned linear controller (500 is the episode's length).
How DDPG learns it seed after seed, beside SB3, is benchmarks/seeds.py.

    python benchmarks/task_file.py [--episodes 10]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ddpg_ros.envs import make_env
from trainer.evaluation import episode_returns, random_policy_return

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
    parser.add_argument("--episodes", type=int, default=10)
    args = parser.parse_args()
    print(f"{Path(args.task).name}, {args.episodes} episodes each: random policy "
          f"{random_policy_return(args.task, args.episodes):.1f}; linear controller "
          f"{linear_controller_return(args.task, args.episodes):.1f}")


if __name__ == "__main__":
    main()
