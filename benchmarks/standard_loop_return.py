"""A trained actor's return through the loop's two faces, beside `trainer eval`.

    .venv/bin/python benchmarks/standard_loop_return.py runs/hc/actor.safetensors [--episodes 5]
    .venv/bin/python benchmarks/standard_loop_return.py runs/cp/actor.safetensors --env examples/cart_pole/task.yaml

The env is a gymnasium MuJoCo id or a task file (default: the checkpoint's). Three figures for
one actor, in one run:
  trainer eval   the actor in-process on the env (noise-free);
  ddpg_ros_msgs  sim_node + policy_node over Observation/Action;
  ros2_control   sim_node interface:=ros2_control + policy_node with the env's `trainer interface`
                 file: joint_states (and a task's sensors/<name>) in, forward_command_controller/commands
                 out, standard messages only.
Episodes last the env's own length (--steps changes it for all three).
Both loops run lockstep (each step waits for its answer: no deadline misses change the return).
The env resets seed only the first episode in the loops (seeds seed, seed+1, ... in trainer eval),
so the figures agree within the spread of the returns, not to the digit.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from loop_processes import ros_env, run_until_sim_exits, start_node


def write_interface(work: Path, env_id: str) -> Path:
    """The env's interface file, as `trainer interface --env ENV --out FILE` writes it."""
    from ddpg_ros.interface.for_env import interface_for_env
    from ddpg_ros.interface.file import dump_interface

    path = work / "interface.yaml"
    path.write_text(dump_interface(interface_for_env(env_id)))
    return path


def run_loop(work: Path, face: str, checkpoint: Path, env_id: str, episodes: int, steps: int, seed: int,
             domain: int) -> list[float]:
    env = ros_env(domain)
    sim_params = {"env_id": env_id, "mode": "lockstep", "action_timeout": 2.0, "seed": seed,
                  "max_steps": (episodes + 1) * steps, "max_episode_steps": steps,  # the last one ends at a reset
                  "stats_file": str(work / f"{face}.json")}
    policy_params = {"checkpoint": str(checkpoint)}
    if face == "ros2_control":
        sim_params["interface"], policy_params["interface"] = "ros2_control", str(write_interface(work, env_id))
    policy = start_node("policy_node", policy_params, env, work / f"{face}_policy.log")
    sim = start_node("sim_node", sim_params, env, work / f"{face}_sim.log")
    run_until_sim_exits(sim, [policy], episodes * steps / 50 + 120, work / f"{face}_sim.log")
    return json.loads((work / f"{face}.json").read_text())["episode_returns"][:episodes]


def episode_length(env_id: str) -> int:
    """The env's own episode length (a task file's episode_steps), 1000 where it has none."""
    from ddpg_ros.envs import make_env

    env = make_env(env_id)
    try:
        return env.spec.max_episode_steps or 1000
    finally:
        env.close()


def trainer_eval(checkpoint: Path, env_id: str, episodes: int, steps: int, seed: int) -> list[float]:
    from ddpg_ros.envs import make_env
    from ddpg_ros.ddpg.policy import Policy
    from trainer.evaluation import episode_returns

    env = make_env(env_id, max_episode_steps=steps)
    try:
        return list(episode_returns(env, Policy.load(checkpoint), range(seed, seed + episodes)))
    finally:
        env.close()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--env", help="default: the checkpoint's env id")
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--steps", type=int, help="steps per episode (default: the env's own)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--domain", type=int, default=os.getpid() % 100 + 1)
    args = parser.parse_args()
    from ddpg_ros.ddpg.checkpoint import load_policy

    env_id = args.env or load_policy(args.checkpoint)[1].env_id
    steps = args.steps or episode_length(env_id)
    rows = {"trainer eval": trainer_eval(args.checkpoint, env_id, args.episodes, steps, args.seed)}
    with tempfile.TemporaryDirectory(prefix="standard_loop_") as tmp:
        for face in ("ddpg_ros_msgs", "ros2_control"):
            rows[face] = run_loop(Path(tmp), face, args.checkpoint, env_id, args.episodes, steps, args.seed,
                                  args.domain)
        interface = (Path(tmp) / "interface.yaml").read_text()
    print(f"{env_id}, {args.checkpoint}, {args.episodes} episodes of at most {steps} steps")
    for name, returns in rows.items():
        print(f"  {name:14s} return {np.mean(returns):9.1f} +- {np.std(returns):6.1f}   "
              f"[{', '.join(f'{r:.1f}' for r in returns)}]")
    print("ros2_control's interface file:\n  " + interface.strip().replace("\n", "\n  "))
    return 0


if __name__ == "__main__":
    sys.exit(main())
