"""A host on the fleet's DDS domain that is not its learner (test_fleet_hosts). It hears the
learner's signed actors (without DDS-Security nothing hides them) and, once its writer is matched
with every robot, sends each kind of actor the learner never sent, one right after each of the
learner's next exports:
  forged    the newest actor's weights changed, a newer version, the learner's key id, signed by this host's key;
  unsigned  the newest actor as it is, a newer version, no signature;
  replayed  the first actor it heard, as the learner sent it;
  crafted   a 1 kB policy file asking for 40 GB of weights, a newer version, signed by this host's key;
each announced as `intruder: sent NAME version V`; it ends with 0 a few seconds later.
Right after an export, because a policy_node keeps only the newest actor message waiting: one
sent at a moment of its own could land just before an export and be pushed out by it (exports
came about 1 s apart), and the robots would never see it.

    python tests/helpers/intruder.py KEY_FILE ROBOTS
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # helpers.*, when run as a program

import rclpy  # noqa: E402
from ddpg_ros_msgs.msg import Policy as PolicyMessage  # noqa: E402

from ddpg_ros.ros import loop_qos  # noqa: E402
from ddpg_ros.ros.names import ACTOR_TOPIC  # noqa: E402
from ddpg_ros.signing import SigningKey, load_signing_key  # noqa: E402
from helpers.policy_messages import changed_weights, crafted, message  # noqa: E402

LINGER_S = 3.0       # the writer stays for the robots' acknowledgements before the process ends
WAIT_S = 180.0


def attack(name: str, first: PolicyMessage, newest: PolicyMessage, key: SigningKey) -> PolicyMessage:
    data, newer, env_id = bytes(newest.data), newest.version + 1, newest.env_id
    if name == "forged":
        return message(changed_weights(data), newer, key, env_id, key_id=newest.key_id)
    if name == "unsigned":
        return message(data, newer, None, env_id)
    if name == "replayed":
        return first
    return message(crafted(data)[0], newer, key, env_id)


def identity(msg: PolicyMessage) -> tuple:
    return msg.version, msg.sha256, bytes(msg.signature)


def spin_until(node, done, what: str) -> None:
    end = time.monotonic() + WAIT_S
    while not done():
        if time.monotonic() > end:
            raise SystemExit(f"intruder: no {what} in {WAIT_S:.0f} s")
        rclpy.spin_once(node, timeout_sec=0.1)


def spin_for(node, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)


def main() -> int:
    key, robots = load_signing_key(sys.argv[1]), int(sys.argv[2])
    rclpy.init()
    node = rclpy.create_node("intruder")
    sent: set[tuple] = set()
    exports: list[PolicyMessage] = []  # what it heard, but for its own messages
    node.create_subscription(PolicyMessage, ACTOR_TOPIC,
                             lambda msg: identity(msg) in sent or exports.append(msg), loop_qos.ACTOR_QOS)
    publisher = node.create_publisher(PolicyMessage, ACTOR_TOPIC, loop_qos.ACTOR_QOS)
    spin_until(node, lambda: exports, "actor from the learner")
    # Its own subscription is matched too.
    spin_until(node, lambda: publisher.get_subscription_count() >= robots + 1, f"match with {robots} robots")
    for name in ("forged", "unsigned", "replayed", "crafted"):
        heard = len(exports)
        spin_until(node, lambda: len(exports) > heard, "next export")
        msg = attack(name, exports[0], exports[-1], key)
        sent.add(identity(msg))
        publisher.publish(msg)
        print(f"intruder: sent {name} version {msg.version}", flush=True)
    spin_for(node, LINGER_S)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
