"""--video's clips read back (trainer.video): their frames decoded with imageio, and the episode
they should hold, run again without rendering."""

from __future__ import annotations

from pathlib import Path

import imageio
import numpy as np

from ddpg_ros.ddpg.checkpoint import load_policy
from ddpg_ros.ddpg.policy import Policy
from ddpg_ros.envs import env_for_actor, make_env
from trainer.evaluation import run_episode


def frames_of(path: Path) -> list[np.ndarray]:
    with imageio.get_reader(path) as reader:
        return [np.asarray(frame) for frame in reader]


def first_episode_steps(actor: Path, seed: int, env_id: str | None = None) -> int:
    """The steps of the actor's noise-free episode from `seed`, run again without rendering."""
    policy_actor, meta = load_policy(actor)
    env = env_for_actor(make_env(env_id or meta.env_id), meta.config)
    try:
        return run_episode(env, Policy(policy_actor, meta), seed)[1]
    finally:
        env.close()


def assert_clip_of(path: Path, steps: int) -> list[np.ndarray]:
    """`path` decodes to a 480x360 frame after the reset and after each of the episode's `steps`, and they change."""
    frames = frames_of(path)
    assert len(frames) == steps + 1, f"{path}: {len(frames)} frames for an episode of {steps} steps"
    assert frames[0].shape == (360, 480, 3)
    assert np.abs(frames[0].astype(int) - frames[-1]).mean() > 0.2, "the first and last frames are the same"
    changed = sum(not np.array_equal(a, b) for a, b in zip(frames, frames[1:]))
    assert changed >= 0.9 * steps, f"only {changed} of {steps} frames differ from the one before"
    return frames
