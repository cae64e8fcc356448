"""Loading a new actor checkpoint without ever losing the one that runs (no rclpy).

`changed()` notices a changed file by (inode, size, mtime); checkpoints are written
atomically (a rename), so a changed inode means a complete new file. A file that fails
to load is remembered by its signature, so a broken file is reported once, not every
poll, and is retried as soon as it changes again.

An actor trained on a task file (its meta.env_id) is checked against the task as it is now:
a task, model or reward changed since training, or a task that no longer loads, is one
warning, and the actor is used all the same. The check compiles the model (7 ms for the
cart-pole example, more for a model with meshes) between two answers, so it runs once per task
and digest, not on every reload of the file trainer bags --watch exports every few seconds.

An actor that replaces a running one takes and gives what it does and has its action bounds
(check_fits): the bounds the node's commands are clipped to are this machine's
(policy_node.action_bounds), first those of the checkpoint file it loaded (`Reloader.bounds`),
and an actor from a file or a message whose metadata names others is refused.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Callable

import numpy as np

from ddpg_ros.ddpg.checkpoint import CheckpointError, PolicyMeta
from ddpg_ros.ddpg.policy import Policy
from ddpg_ros.envs import task_change_message
from ddpg_ros.task.task_file import TaskError, is_task_path


def _signature(path: Path):
    try:
        st = os.stat(path)
    except OSError:
        return None
    return (st.st_ino, st.st_size, st.st_mtime_ns)


def task_warning(meta: PolicyMeta) -> str:
    """The warning for an actor whose task changed since it was trained on it, naming both
    digests, or whose task no longer loads ("" when unchanged, or not trained on a task file)."""
    if not (is_task_path(meta.env_id) and meta.task_digest):
        return ""
    from ddpg_ros.task.env import current_digest  # lazy: mujoco (0.3 s), which a gymnasium id's actor never needs

    try:
        now = current_digest(meta.env_id)
    except (TaskError, OSError) as exc:
        return (f"could not check whether the task changed since the actor was trained (task digest then "
                f"{meta.task_digest[:16]}): {exc}")
    return task_change_message(meta.env_id, meta.task_digest, now)


def check_fits(source: str, running: PolicyMeta, new: PolicyMeta) -> None:
    """CheckpointError unless the new actor (from `source`) takes and gives what the running one
    does: obs_dim, act_dim and input width (the observation, and the last action where it takes it),
    and its action bounds are the running one's."""
    if (running.obs_dim, running.act_dim, running.input_dim) != (new.obs_dim, new.act_dim, new.input_dim):
        raise CheckpointError(
            f"{source}: new actor has obs_dim={new.obs_dim}, act_dim={new.act_dim}, input {new.input_dim}; "
            f"the running one has obs_dim={running.obs_dim}, act_dim={running.act_dim}, input {running.input_dim}")
    if not same_bounds(new, *bounds_of(running)):
        raise CheckpointError(f"{source}: new actor has action bounds {described_bounds(*bounds_of(new))}; "
                              f"the running one has {described_bounds(*bounds_of(running))}")


def bounds_of(meta: PolicyMeta) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of an actor's metadata as float32, the dtype of the action spaces they were taken from."""
    return np.asarray(meta.action_low, np.float32), np.asarray(meta.action_high, np.float32)


def same_bounds(meta: PolicyMeta, low: np.ndarray, high: np.ndarray) -> bool:
    """Whether the actor of `meta` has action bounds `low`, `high` (NaN equals nothing)."""
    own_low, own_high = bounds_of(meta)
    return np.array_equal(own_low, low) and np.array_equal(own_high, high)


def described_bounds(low: np.ndarray, high: np.ndarray) -> str:
    """Bounds in words, for a refusal: low [-2] high [2]."""
    def values(array):
        return "[" + ", ".join(f"{float(v):g}" for v in array) + "]"
    return f"low {values(low)} high {values(high)}"


class TaskCheck:
    """task_warning of each actor loaded, told to `warn`, once per task and digest."""

    def __init__(self, warn: Callable[[str], None] | None):
        self.warn = warn
        self.checked: set[tuple[str, str]] = set()  # (env_id, task digest)

    def __call__(self, meta: PolicyMeta) -> None:
        key = (meta.env_id, meta.task_digest)
        if self.warn is None or key in self.checked:
            return
        self.checked.add(key)
        changed = task_warning(meta)
        if changed:
            self.warn(changed)


class Reloader:
    def __init__(self, path: Path, warn: Callable[[str], None] | None = None):
        """`warn` hears the task check of each actor loaded (task_warning)."""
        self.path = Path(path)
        self.bounds: tuple[np.ndarray, np.ndarray] | None = None  # the file's first actor's: the local ones
        self.task_check = TaskCheck(warn)
        self.loaded_signature = None
        self.failed_signature = None
        self.last_error = ""
        self.loads = 0
        self.failures = 0
        self.last_load_ms = 0.0

    def load(self, current: Policy | None = None) -> Policy:
        """A new Policy from the file, or CheckpointError (the caller keeps `current`)."""
        signature = _signature(self.path)
        t0 = time.perf_counter()
        try:
            policy = Policy.load(self.path)
            if current is not None:
                check_fits(str(self.path), current.meta, policy.meta)
        except CheckpointError as exc:
            self.failures += 1
            self.failed_signature = signature
            self.last_error = str(exc)
            raise
        self.last_load_ms = (time.perf_counter() - t0) * 1e3
        self.loads += 1
        self.loaded_signature = signature
        if self.bounds is None:
            self.bounds = bounds_of(policy.meta)
        self.failed_signature = None
        self.last_error = ""
        self.task_check(policy.meta)
        return policy

    def changed(self) -> bool:
        """True when the file differs from what was last loaded or last failed."""
        signature = _signature(self.path)
        return signature is not None and signature not in (self.loaded_signature, self.failed_signature)
