"""Actors delivered on policy_node's actor_topic as ddpg_ros_msgs/Policy messages, checked as a
file reload is (no rclpy: the node hands each message in).

Each message's checks, in this order: its `data` is no larger than max_actor_bytes (before it
is hashed or copied); with trusted_keys, one of those keys signed its fields; `data` hashes to
its `sha256`; with trusted_keys, its version is newer than the newest taken from its key
(policy_node.actor_trust); and only then is it parsed. Its actor is used when, also, it is a
ddpg_ros policy file (safetensors, parsed from the bytes with nothing written to disk; a pickle
is refused by name and never unpickled); the actor is for the message's `env_id` and, with an
actor running, for the running one's env (task files by their resolved path); it takes and gives
what the running actor does (obs_dim, act_dim, input width), and fits the interface file where
policy_node has one. Otherwise it is refused with its reason (counted; the last one is kept for
/diagnostics until a message is taken) and the running actor stays (policy_node.actor_keeper.take).
An actor trained on a task file is checked against the task as it is now, as a file's is (a
warning, once per task digest).
"""

from __future__ import annotations

import hashlib
import time
from typing import Callable

from ddpg_ros.ddpg.checkpoint import CheckpointError, load_policy_bytes
from ddpg_ros.ddpg.limits import MAX_POLICY_BYTES
from ddpg_ros.ddpg.policy import Policy
from ddpg_ros.envs import same_env
from ddpg_ros.interface.file import Interface, InterfaceError, check_against_actor
from policy_node.action_bounds import env_bounds_of
from policy_node.actor_trust import ActorRefused, ActorTrust
from policy_node.reloader import TaskCheck, check_fits

# A refusal's reason may quote what the sender wrote (an env id of any length): one line of this
# much at most, in the log and on /diagnostics.
MAX_REASON_CHARS = 1000


def _expected_dims(running: Policy | None, interface: Interface | None) -> tuple[int, int] | None:
    """The (obs_dim, act_dim) an actor must have, which the parser checks before it builds a tensor:
    the running actor's, else the interface file's where its action lists a size (joints, fields
    or bounds); None when neither says."""
    if running is not None:
        return running.meta.obs_dim, running.meta.act_dim
    if interface is None:
        return None
    sink = interface.action
    act_dims = {len(sink.joints), len(sink.paths), len(sink.low or ())} - {0}
    return (interface.obs_dim, act_dims.pop()) if len(act_dims) == 1 else None


class ActorMessages:
    """What came on `topic` ("": none is subscribed to), taken from whom `trust` says and no larger
    than `max_bytes`: the counts and the last refusal."""

    def __init__(self, topic: str, warn: Callable[[str], None] | None = None, trust: ActorTrust | None = None,
                 max_bytes: int = MAX_POLICY_BYTES):
        """`warn` hears the task check of each actor taken (reloader.task_warning)."""
        self.topic, self.max_bytes = topic, max_bytes
        self.trust = trust or ActorTrust({})
        self.task_check = TaskCheck(warn)
        self.taken = 0
        self.refused = 0
        self.last_error = ""
        self.last_signer = ""  # the key id of the last actor taken ("" none, or unchecked)
        self.last_load_ms = 0.0

    def source(self, msg) -> str:
        """A message's actor in words: its topic and version."""
        return f"{self.topic} version {msg.version}"

    def check(self, msg, running: Policy | None, interface: Interface | None) -> tuple[Policy, str]:
        """The actor of a Policy message (anything with version, env_id, sha256, data, key_id and
        signature) and the key that signed it ("" unchecked), checked against the `running` one and
        the `interface`; a ValueError (CheckpointError, ActorRefused, SignatureRefused) says why it
        is refused."""
        t0 = time.perf_counter()
        source = self.source(msg)
        signer = self._check_sender(msg, source)
        data = bytes(msg.data)
        policy = Policy(*load_policy_bytes(data, source, _expected_dims(running, interface)))
        meta = policy.meta
        if not same_env(msg.env_id, meta.env_id):
            raise CheckpointError(f"{source}: the message says env {msg.env_id!r}, its actor is for {meta.env_id!r}")
        if running is None:  # the first actor: its bounds against its env's as made here, never its own word
            refusal = env_bounds_of(meta)[1]
            if refusal:
                raise CheckpointError(f"{source}: {refusal}")
        else:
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
        return policy, signer

    def _check_sender(self, msg, source: str) -> str:
        """What is checked before the data is parsed: its size (before it is hashed or copied), the
        signature of its fields, its sha256 and its version; the signer's key id ("" unchecked).
        SignatureRefused and ActorRefused say why not (`refuse` puts the source before their reason)."""
        size = len(msg.data)
        if size > self.max_bytes:
            raise ActorRefused(f"{source}: {size} bytes of data, more than max_actor_bytes ({self.max_bytes})")
        signer = self.trust.signer(msg)
        digest = hashlib.sha256(msg.data).hexdigest()
        if digest != msg.sha256.lower():
            raise ActorRefused(f"{source}: its data ({size} bytes) has sha256 {digest}, the message says "
                               f"{msg.sha256[:80]!r}")
        self.trust.check_version(signer, msg.version)
        return signer

    def took(self, policy: Policy, signer: str, version: int) -> None:
        """A checked actor, signed by `signer`, is in use: its version is the newest of that key
        (in actor_state first: ActorRefused if it cannot be written, and it is not taken)."""
        self.trust.record(signer, version)
        self.taken += 1
        self.last_error, self.last_signer = "", signer
        self.task_check(policy.meta)

    def refuse(self, msg, exc: Exception) -> str:
        """`msg` refused for `exc`: counted, and its reason on one line, starting with the message's
        source (returned). A ValueError is a reason of ours (or the parser's); any other error is
        named by its type."""
        self.refused += 1
        reason = " ".join((str(exc) if isinstance(exc, ValueError) else f"{type(exc).__name__}: {exc}").split())
        source = self.source(msg)
        reason = reason if reason.startswith(source) else f"{source}: {reason}"
        self.last_error = reason if len(reason) <= MAX_REASON_CHARS else reason[:MAX_REASON_CHARS] + " ..."
        return self.last_error

    def statistics(self) -> dict:
        return {"actor_topic": self.topic, "actors_taken": self.taken, "actors_refused": self.refused,
                "last_actor_error": self.last_error, "last_actor_key_id": self.last_signer}
