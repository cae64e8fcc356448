"""A trained actor's return through the loop's two faces, beside `trainer eval`.

    .venv/bin/python benchmarks/standard_loop_return.py runs/hc/actor.safetensors [--episodes 5]

Three figures for one actor, in one run:
  trainer eval   the actor in-process on the gymnasium env (noise-free);
  ddpg_ros_msgs  sim_node + policy_node over Observation/Action;
  ros2_control   sim_node interface:=ros2_control + policy_node with the env's `trainer interface`
                 file: joint_states in, forward_command_controller/commands out, standard messages only.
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

def run_loop(work: Path, face: str, checkpoint: Path, env_id: str, episodes: int, steps: int, seed: int,
             domain: int) -> list[float]:
    env = ros_env(domain)
    sim_params = {"env_id": env_id, "mode": "lockstep", "action_timeout": 2.0, "seed": seed,
                  "max_steps": (episodes + 1) * steps, "max_episode_steps": steps,  # the last one ends at a reset
                  "stats_file": str(work / f"{face}.json")}
    policy_params = {"checkpoint": str(checkpoint)}
    if face == "ros2_control":
        from ddpg_ros.ros.env_interface import interface_for_env
        from ddpg_ros.ros.interface_file import dump_interface

        (work / "interface.yaml").write_text(dump_interface(interface_for_env(env_id)))
        sim_params["interface"], policy_params["interface"] = "ros2_control", str(work / "interface.yaml")
    policy = start_node("policy_node", policy_params, env, work / f"{face}_policy.log")
    sim = start_node("sim_node", sim_params, env, work / f"{face}_sim.log")
    run_until_sim_exits(sim, [policy], episodes * steps / 50 + 120, work / f"{face}_sim.log")
    return json.loads((work / f"{face}.json").read_text())["episode_returns"][:episodes]


def trainer_eval(checkpoint: Path, env_id: str, episodes: int, seed: int) -> list[float]:
    from ddpg_ros.envs import make_env
    from ddpg_ros.ddpg.policy import Policy
    from trainer.evaluation import episode_returns

    env = make_env(env_id)
    try:
        return list(episode_returns(env, Policy.load(checkpoint), range(seed, seed + episodes)))
    finally:
        env.close()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--env", help="default: the checkpoint's env id")
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--steps", type=int, default=1000, help="steps per episode")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--domain", type=int, default=os.getpid() % 100 + 1)
    args = parser.parse_args()
    from ddpg_ros.ddpg.checkpoint import load_policy

    env_id = args.env or load_policy(args.checkpoint)[1].env_id
    rows = {"trainer eval": trainer_eval(args.checkpoint, env_id, args.episodes, args.seed)}
    with tempfile.TemporaryDirectory(prefix="standard_loop_") as tmp:
        for face in ("ddpg_ros_msgs", "ros2_control"):
            rows[face] = run_loop(Path(tmp), face, args.checkpoint, env_id, args.episodes, args.steps, args.seed,
                                  args.domain)
    print(f"{env_id}, {args.checkpoint}, {args.episodes} episodes of {args.steps} steps")
    for name, returns in rows.items():
        print(f"  {name:14s} return {np.mean(returns):9.1f} +- {np.std(returns):6.1f}   "
              f"[{', '.join(f'{r:.1f}' for r in returns)}]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
