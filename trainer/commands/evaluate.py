"""noise-free episodes of a policy file

`trainer eval ACTOR` runs the actor without exploration noise for --episodes episodes, reset
with seeds --seed, --seed + 1, ..., and prints their mean return and its spread.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ddpg_ros.ddpg.checkpoint import load_policy
from ddpg_ros.ddpg.policy import Policy
from ddpg_ros.envs import env_for_actor, make_env
from trainer.commands.options import Count, check_actor_fits
from trainer.evaluation import episode_returns


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--env", help="default: the env id in the checkpoint")
    parser.add_argument("--episodes", type=int, action=Count, default=10)
    parser.add_argument("--seed", type=int, default=0)


def main(args: argparse.Namespace) -> int:
    actor, meta = load_policy(args.checkpoint)
    policy = Policy(actor, meta)
    env = make_env(args.env or meta.env_id)
    check_actor_fits(args.checkpoint, meta, env)
    returns = episode_returns(env_for_actor(env, meta.config), policy, range(args.seed, args.seed + args.episodes))
    print(f"{env.spec.id}: return {np.mean(returns):.2f} +- {np.std(returns):.2f} over {args.episodes} episodes")
    return 0
