"""Actors delivered on policy_node's actor_topic as ddpg_ros_msgs/Policy messages, checked as a
file reload is (no rclpy: the node hands each message in).

A message's actor is used only when all of this holds: `data` hashes to its `sha256`; it is a
ddpg_ros policy file (safetensors, parsed from the bytes with nothing written to disk; a pickle
is refused by name and never unpickled); the actor is for the message's `env_id` and, with an
actor running, for the running one's env (task files by their resolved path); it takes and gives
what the running actor does (obs_dim, act_dim, input width), and fits the interface file where
policy_node has one. Otherwise it is refused with its reason (counted; the last one is kept for
/diagnostics until a message is taken) and the running actor stays. An actor trained on a task
file is checked against the task as it is now, as a file's is (a warning, once per task digest).
"""

from __future__ import annotations

import hashlib
import time
from typing import Callable

from ddpg_ros.ddpg.checkpoint import CheckpointError, load_policy_bytes
from ddpg_ros.ddpg.policy import Policy
from ddpg_ros.envs import same_env
from ddpg_ros.interface.file import Interface, InterfaceError, check_against_actor
from policy_node.reloader import TaskCheck, check_fits


class ActorMessages:
    """What came on `topic` ("": none is subscribed to): the counts and the last refusal."""

    def __init__(self, topic: str, warn: Callable[[str], None] | None = None):
        """`warn` hears the task check of each actor taken (reloader.task_warning)."""
        self.topic = topic
        self.task_check = TaskCheck(warn)
        self.taken = 0
        self.refused = 0
        self.last_error = ""
        self.last_load_ms = 0.0

    def source(self, msg) -> str:
        """A message's actor in words: its topic and version."""
        return f"{self.topic} version {msg.version}"

    def check(self, msg, running: Policy | None, interface: Interface | None) -> Policy:
        """The actor of a Policy message (anything with version, env_id, sha256 and data), checked
        against the `running` one and the `interface`; CheckpointError says why it is refused."""
        t0 = time.perf_counter()
        source = self.source(msg)
        data = bytes(msg.data)
        digest = hashlib.sha256(data).hexdigest()
        if digest != msg.sha256.lower():
            raise CheckpointError(f"{source}: its data ({len(data)} bytes) has sha256 {digest}, "
                                  f"the message says {msg.sha256!r}")
        policy = Policy(*load_policy_bytes(data, source))
        meta = policy.meta
        if not same_env(msg.env_id, meta.env_id):
            raise CheckpointError(f"{source}: the message says env {msg.env_id!r}, its actor is for {meta.env_id!r}")
        if running is not None:
            if not same_env(meta.env_id, running.meta.env_id):
                raise CheckpointError(f"{source}: an actor for {meta.env_id!r}; the running one is for "
                                      f"{running.meta.env_id!r}")
            check_fits(source, running.meta, meta)
        if interface is not None:
            try:
                check_against_actor(interface, meta.obs_dim, meta.act_dim)
            except InterfaceError as exc:
                raise CheckpointError(f"{source}: does not fit the interface file: {exc}") from exc
        self.last_load_ms = (time.perf_counter() - t0) * 1e3
        return policy

    def took(self, policy: Policy) -> None:
        """A checked actor is in use."""
        self.taken += 1
        self.last_error = ""
        self.task_check(policy.meta)

    def refuse(self, exc: Exception) -> str:
        """A message refused for `exc`: counted, and its reason on one line (returned)."""
        self.refused += 1
        self.last_error = " ".join(str(exc).split())
        return self.last_error

    def statistics(self) -> dict:
        return {"actor_topic": self.topic, "actors_taken": self.taken, "actors_refused": self.refused,
                "last_actor_error": self.last_error}
