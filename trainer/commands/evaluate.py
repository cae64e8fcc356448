"""noise-free episodes of a policy file

`trainer eval ACTOR` runs the actor without exploration noise for --episodes episodes, reset
with seeds --seed, --seed + 1, ..., and prints their mean return and its spread; `--video FILE.mp4`
records the first of them (trainer.video).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ddpg_ros.ddpg.checkpoint import load_policy
from ddpg_ros.ddpg.policy import Policy
from ddpg_ros.envs import env_for_actor, make_env
from ddpg_ros.errors import OptionError
from trainer.commands.options import Count, check_actor_fits
from trainer.evaluation import episode_returns
from trainer.video import ClipRecorder, check_renderable, prepare_gl


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--env", help="default: the env id in the checkpoint")
    parser.add_argument("--episodes", type=int, action=Count, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--video", type=Path, metavar="FILE.mp4",
                        help="a clip of the first episode (MuJoCo envs; rendered offscreen, MUJOCO_GL=egl by default)")


def main(args: argparse.Namespace) -> int:
    if args.video is not None:
        if args.video.suffix != ".mp4" or args.video.is_dir():
            raise OptionError(f"--video {args.video}: give a file name ending in .mp4")
        prepare_gl()  # before mujoco is imported, which reads MUJOCO_GL once
    actor, meta = load_policy(args.checkpoint)
    policy = Policy(actor, meta)
    env = make_env(args.env or meta.env_id)
    check_actor_fits(args.checkpoint, meta, env)
    if args.video is not None:
        check_renderable(env, env.spec.id)
    seeds = range(args.seed, args.seed + args.episodes)
    returns = _recorded_first(env_for_actor(env, meta.config), policy, seeds, args.video)
    print(f"{env.spec.id}: return {np.mean(returns):.2f} +- {np.std(returns):.2f} over {args.episodes} episodes")
    return 0


def _recorded_first(env, policy, seeds: range, video: Path | None) -> np.ndarray:
    """The episodes' returns, the first one recorded into `video` (where a GL backend starts)."""
    if video is None:
        return episode_returns(env, policy, seeds)
    recorder = ClipRecorder(env)
    try:
        clip = recorder.record(video, policy, seeds[0])
    finally:
        recorder.close()
    if clip is None:
        return episode_returns(env, policy, seeds)
    print(clip.describe())
    return np.concatenate([[clip.episode_return], episode_returns(env, policy, seeds[1:])])
