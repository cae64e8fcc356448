"""Actor files that are valid checkpoints and behave badly: one whose output is NaN for some
inputs, one whose metadata claims other action bounds than its env's, and either as the
ddpg_ros_msgs/Policy message a trainer would publish."""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

import torch

from ddpg_ros.ddpg.checkpoint import load_policy, save_policy

# The first hidden unit's weight on observation value 0: x0 >= ~1.2 overflows float32 (3.4e38) to
# inf, which the next layer's mixed signs turn into NaN; x0 <= 0 (ReLU) and x0 = 0 leave it finite.
NAN_WEIGHT = 3e38


def nan_prone(path: Path, out: Path) -> Path:
    """`path`'s actor saved at `out` with NAN_WEIGHT: its action is NaN where observation[0] >= 2,
    finite where observation[0] <= 0."""
    actor, meta = load_policy(path)
    with torch.no_grad():
        actor.body[0].weight[0, 0] = NAN_WEIGHT
    save_policy(out, actor, meta)
    return out


def with_bounds(path: Path, out: Path, low: list[float], high: list[float]) -> Path:
    """`path`'s actor saved at `out` with metadata claiming the action bounds `low`, `high`."""
    actor, meta = load_policy(path)
    save_policy(out, actor, dataclasses.replace(meta, action_low=list(low), action_high=list(high)))
    return out


def policy_message(path: Path, version: int):
    """The ddpg_ros_msgs/Policy message of the actor file at `path` (unsigned), as trainer --publish-actor makes it."""
    from ddpg_ros_msgs.msg import Policy as PolicyMessage

    data = path.read_bytes()
    msg = PolicyMessage(version=version, env_id=load_policy(path)[1].env_id, sha256=hashlib.sha256(data).hexdigest())
    msg.data = data
    return msg
