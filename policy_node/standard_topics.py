"""policy_node with an interface file: standard topics in, a standard command out.

Each input topic is subscribed to once (best effort, newest only: it matches reliable and
best-effort publishers alike, and an old state is worse than none). A message on the
trigger topic, or the timer at rate_hz, composes the observation from the newest input of
each topic (on a trigger, messages still waiting in another input's queue are taken first),
runs the actor and publishes one command. A tick that cannot be acted on (a missing joint,
NaN, a wrong size, an input older than max_age) sends nothing; the reason is counted and
logged (at once, then with a gap that widens to a minute while it lasts). What is acted on, counted and timed is the node's
policy_node.responder.Responder, as for Observation messages.
"""

from __future__ import annotations

import time

import numpy as np
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ddpg_ros.ddpg.action_scaler import ActionScaler
from ddpg_ros.ddpg.policy import Policy
from ddpg_ros.interface.message_types import import_message
from ddpg_ros.interface.file import Interface, check_against_actor, load_interface
from ddpg_ros.ros.lean import LeanWait
from ddpg_ros.interface.messages import CommandBuilder, Composer
from policy_node.responder import Responder

INPUT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                       durability=DurabilityPolicy.VOLATILE)
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)


class StandardTopics:
    """`responder` replies to each composed observation, counting what is not acted on and what
    is, and hears of each input's arrival."""

    def __init__(self, node, interface: Interface, responder: Responder):
        self.node, self.interface, self.responder = node, interface, responder
        self.composer = Composer(interface)
        self.builder = CommandBuilder(interface.action)
        sink = interface.action
        self.scaler = ActionScaler(sink.low, sink.high) if sink.low is not None else None
        self.publisher = node.create_publisher(self.builder.msg_class, sink.topic, COMMAND_QOS)
        self.period_s = 1.0 / interface.rate_hz if interface.rate_hz > 0 else 0.0
        self.last_trigger_at: float | None = None
        self.last_action: np.ndarray | None = None
        self.before_trigger: list = []  # the other inputs' subscriptions, taken from before each trigger

    @classmethod
    def from_file(cls, node, path: str, policy: Policy | None, responder: Responder) -> StandardTopics:
        """The standard topics of interface file `path`, checked against the actor where there is
        one (InterfaceError; an actor that comes on actor_topic is checked against it as it comes)."""
        interface = load_interface(path)
        if policy is not None:
            check_against_actor(interface, policy.meta.obs_dim, policy.meta.act_dim)
        return cls(node, interface, responder)

    def subscribe(self) -> list:
        """One subscription per input topic (made last, right before the node spins), the trigger's
        last: rclpy's executor serves the subscriptions one wait found ready in the order they were
        made, and LeanWait in this list's order, so when sim_node's sensors/<name> and the joint_states
        that follows them (the trigger) wait together, the sensors are taken first."""
        trigger = self.interface.trigger
        inputs = sorted(self.interface.topics, key=lambda topic_and_type: topic_and_type[0] == trigger)  # stable
        subscriptions = [self.node.create_subscription(import_message(type_name), topic,
                                                       lambda msg, t=topic: self._on_input(t, msg), INPUT_QOS)
                         for topic, type_name in inputs]
        self.before_trigger = subscriptions[:-1] if trigger else []
        return subscriptions

    def _on_input(self, topic: str, msg) -> None:
        now = time.monotonic()
        self.responder.note_input(now)
        self.composer.receive(topic, msg, now)
        if topic == self.interface.trigger:
            # Order alone is not enough: the executor's slack spin_once(0) goes on serving the ready
            # set of an earlier wait, so it can take a joint_states that came after a sensor it does
            # not know is waiting (cart_pole, lockstep: 30 of 3001 ticks, and 552 of 2699 on a loaded
            # machine, acted on the step before's gyro; 0 of 9003 with this). What was published
            # before the trigger is in its queue by now: take it.
            for subscription in self.before_trigger:
                LeanWait.take(subscription)
            if self.last_trigger_at is not None:  # the control period, for JointTrajectory's time_from_start
                interval = now - self.last_trigger_at
                self.period_s = interval if not self.period_s else 0.9 * self.period_s + 0.1 * interval
            self.last_trigger_at = now
            self.tick(getattr(getattr(msg, "header", None), "stamp", None))

    def tick(self, stamp=None) -> None:
        """Compose, act, publish (or, counted by the responder, not)."""
        reply = self.responder.respond_composed(self.composer, self.scaler)
        if reply is not None:
            self._publish(reply.action, stamp)

    def send_safe(self, kind: str, local: ActionScaler | None, act_dim: int) -> np.ndarray:
        """One command that leaves the robot safe: `zero` (moved into the interface's bounds, else
        the `local` ones where there are any), or `hold` the last one."""
        scaler = self.scaler or local
        action = self.last_action
        if kind == "zero" or action is None:
            zero = np.zeros(act_dim)
            action = zero if scaler is None else np.clip(zero, scaler.low, scaler.high)
        self._publish(action, None)
        return action

    def _publish(self, action: np.ndarray, stamp) -> None:
        self.last_action = action
        self.publisher.publish(self.builder.build(action, stamp or self.node.get_clock().now().to_msg(),
                                                  self.period_s))
