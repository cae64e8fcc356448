"""The bounds policy_node scales and clips its actions to: this machine's, never a message's (no rclpy).

The actor's [-1, 1] is scaled to the interface file's `low`/`high` where it gives them
(policy_node.standard_topics), and otherwise to the local bounds `LocalBounds` keeps for each
actor: those of the checkpoint file the node loaded from its own disk (`Reloader.bounds`, which
every actor replacing a running one must have: policy_node.reloader.check_fits), or, with no
checkpoint (actors on actor_topic only), the action space of the actor's env made here: a task
file on this machine (its actuators' ctrlrange, as TaskEnv's action space) or a gymnasium id
registered in this install. An actor whose own bounds (its metadata's) are not the local ones is
not answered with; the reason is kept for the responder to count and log.
"""

from __future__ import annotations

import functools

import gymnasium as gym
import numpy as np

from ddpg_ros.ddpg.action_scaler import ActionScaler
from ddpg_ros.ddpg.checkpoint import PolicyMeta
from ddpg_ros.envs import EnvError, make_env
from ddpg_ros.task.task_file import TaskError, is_task_path, read_task_file
from policy_node.reloader import described_bounds, same_bounds


@functools.lru_cache(maxsize=16)
def env_action_bounds(env_id: str) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of `env_id`'s action space as this machine makes it, float32 (EnvError, TaskError),
    each env made once per process.

    An id must already be in gymnasium's registry: `module:Env-v0`, which gym.make resolves by
    importing `module`, is refused, since the id may come from a message. A task file's model is
    compiled (7 ms for the cart-pole example) and its reward never imported."""
    if is_task_path(env_id):
        from ddpg_ros.task.layout import compile_model, resolve  # lazy: mujoco (0.3 s), which ids need not pay

        task = read_task_file(env_id)
        layout = resolve(task, compile_model(task))
        return layout.low.astype(np.float32), layout.high.astype(np.float32)
    if env_id not in gym.registry:
        raise EnvError(f"{env_id!r} is no gymnasium env registered here")
    env = make_env(env_id)  # HalfCheetah-v5: 140 ms with mujoco's import, once per env id
    try:
        return env.action_space.low.astype(np.float32), env.action_space.high.astype(np.float32)
    finally:
        env.close()


def env_bounds_of(meta: PolicyMeta) -> tuple[tuple[np.ndarray, np.ndarray] | None, str]:
    """The local bounds of an actor with no checkpoint file behind it (`meta`, its metadata): those
    of its env as made here (None where it cannot be made here), and why the actor is not to be
    used: its own bounds are other ones, or there are none ("" when it is to be used)."""
    try:
        local = env_action_bounds(meta.env_id)
    except (EnvError, TaskError, OSError) as exc:
        return None, f"no local action bounds for {meta.env_id!r}: {exc}"
    return local, _difference(meta, local, f"the action space of {meta.env_id} made here")


def _difference(meta: PolicyMeta, local: tuple[np.ndarray, np.ndarray], whose: str) -> str:
    if same_bounds(meta, *local):
        return ""
    own = np.asarray(meta.action_low), np.asarray(meta.action_high)
    return f"its action bounds are {described_bounds(*own)}; the local ones, {whose}, are {described_bounds(*local)}"


class LocalBounds:
    """The local bounds of each actor policy_node answers with (policy_node.actor_keeper.Actor),
    checked once per actor: `check` is one identity test on the hot path after the first."""

    def __init__(self):
        self.actor = None  # the actor last checked
        self.scaler: ActionScaler | None = None  # its local bounds; None where there are none to be had
        self.refusal = ""  # why it is not answered with ("" when it is)

    def check(self, actor) -> bool:
        """Whether `actor`'s own bounds are the local ones (then `scaler` holds them, else `refusal` says why)."""
        if actor is not self.actor:
            self.actor = actor
            self.scaler, self.refusal = self._checked(actor)
        return not self.refusal

    @staticmethod
    def _checked(actor) -> tuple[ActionScaler | None, str]:
        meta = actor.policy.meta
        if actor.reloader is not None:
            local = actor.reloader.bounds
            return ActionScaler(*local), _difference(meta, local, f"those of {actor.reloader.path}")
        local, refusal = env_bounds_of(meta)
        return (None if local is None else ActionScaler(*local)), refusal
