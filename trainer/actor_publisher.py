"""`--publish-actor TOPIC`: every actor the trainer exports, also published as a ddpg_ros_msgs/Policy.

The only trainer module that imports rclpy, and only `--publish-actor` imports it (trainer
runs without ROS otherwise). It has its own rclpy context and node, so it stays apart from
anything else in the process; discovery is this host's unless the user set a range, as for
every ddpg_ros executable. The message is the file's bytes exactly as written, with their
sha256 and, with --signing-key, the key id and the Ed25519 signature over version, env id and
sha256 (ddpg_ros.signing): policy_node (actor_topic, trusted_keys) checks them before it loads
the actor; signed versions go on above the newest the key signed in earlier runs
(trainer.signed_versions). QoS reliable,
transient local, depth 1 (ddpg_ros.ros.loop_qos.ACTOR_QOS): DDS replays the newest actor to a
policy_node that subscribes later from its own threads, so the trainer never spins this node.
"""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

import rclpy
from ddpg_ros_msgs.msg import Policy as PolicyMessage
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.exceptions import InvalidTopicNameException
from rclpy.signals import SignalHandlerOptions

from ddpg_ros.ddpg.checkpoint import PolicyMeta
from ddpg_ros.errors import OptionError
from ddpg_ros.ros import loop_qos
from ddpg_ros.ros.discovery import localhost_by_default
from ddpg_ros.signing import SigningKey
from trainer.signed_versions import SignedVersions

# At the end of a run, how long the last actor may take to be acknowledged by every policy_node
# matched: a reliable sample still in flight is lost when the writer goes. Bounded, because a
# policy_node killed without a goodbye stays matched until its DDS lease ends (20 s).
ACKNOWLEDGE_TIMEOUT_S = 3.0


class ActorPublisher:
    """A Policy message on `topic` for each policy file written (publish_file), signed with
    `signing_key` (None: unsigned), until close()."""

    def __init__(self, topic: str, signing_key: SigningKey | None = None):
        """OptionError for a topic name ROS refuses, or a key's version count that cannot be used."""
        localhost_by_default()
        self.topic, self.signing_key = topic, signing_key
        self.versions = (SignedVersions(signing_key.path, signing_key.key_id)
                         if signing_key is not None and signing_key.path is not None else None)
        self.publisher = None
        self.published = 0
        self.context = Context()
        # No signal handlers: trainer's Ctrl-C stays a KeyboardInterrupt that ends the run cleanly.
        rclpy.init(args=[], context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("trainer", context=self.context)
        try:
            self.publisher = self.node.create_publisher(PolicyMessage, topic, loop_qos.ACTOR_QOS)
        except InvalidTopicNameException as exc:
            self.close()
            reason = str(exc).splitlines()[0].removeprefix("Invalid topic name: ").rstrip(":")
            raise OptionError(f"--publish-actor {topic!r} is not a topic name: {reason}") from None
        self.resolved_topic = self.publisher.topic_name

    def numbered(self, meta: PolicyMeta) -> PolicyMeta:
        """`meta` with the version its actor is published (and saved) under: signed, above every
        version its key signed before."""
        if self.versions is None:
            return meta
        return dataclasses.replace(meta, policy_version=self.versions.renumbered(meta.policy_version))

    def publish_file(self, path: Path, meta: PolicyMeta) -> None:
        """The policy file at `path` (just written, described by `meta`) as a Policy message:
        version = meta.policy_version, env_id = meta.env_id, data = the file's bytes, and with a
        signing key its key_id and signature over those."""
        data = Path(path).read_bytes()
        msg = PolicyMessage(version=meta.policy_version, env_id=meta.env_id, sha256=hashlib.sha256(data).hexdigest())
        msg.data = data
        if self.signing_key is not None:
            msg.key_id = self.signing_key.key_id
            msg.signature = self.signing_key.sign(msg.version, msg.env_id, msg.sha256)
            if self.versions is not None:
                self.versions.record(msg.version)
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.header.frame_id = meta.env_id
        self.publisher.publish(msg)
        self.published += 1

    def close(self) -> None:
        """Let the matched subscribers acknowledge the last actor (ACKNOWLEDGE_TIMEOUT_S at most), then go."""
        if not self.context.ok():
            return
        if self.published:
            self.publisher.wait_for_all_acked(Duration(seconds=ACKNOWLEDGE_TIMEOUT_S))
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)

    def __enter__(self) -> "ActorPublisher":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
