"""What policy_node answers, subscribed to while it is active with an actor: Observation, or an
interface file's standard topics with their rate_hz tick (a trigger topic ticks by itself).

With lean_wait the node's thread waits on the inputs alone (ddpg_ros.ros.lean.LeanWait) and
ticks at rate_hz between two waits; otherwise the executor serves them and a timer ticks.
"""

from __future__ import annotations

import math
import time
from typing import Callable

from ddpg_ros_msgs.msg import Observation

from ddpg_ros.ros import loop_qos, names
from ddpg_ros.ros.lean import LeanWait
from policy_node.standard_topics import StandardTopics


class Inputs:
    """The node's input subscriptions, with `lean_wait` waited on by the node's thread."""

    def __init__(self, node, lean_wait: bool):
        self.node, self.lean_wait = node, lean_wait
        self.subscriptions: list = []
        self.topics: StandardTopics | None = None
        self.lean: LeanWait | None = None  # while subscribed, with lean_wait
        self.rate_timer = None  # while subscribed to standard topics at rate_hz, without lean_wait
        self.tick_period, self.next_tick = 0.0, math.inf  # the interface's rate_hz, while subscribed

    @property
    def listening(self) -> bool:
        return bool(self.subscriptions)

    def subscribe(self, topics: StandardTopics | None, on_observation: Callable[[Observation], None]) -> None:
        """Subscribe to `topics`' inputs, or to Observation for `on_observation` (last, right before
        answering: with a depth-1 queue, what arrives before would be dropped unanswered)."""
        node = self.node
        self.topics = topics
        self.subscriptions = topics.subscribe() if topics else [node.create_subscription(
            Observation, names.OBSERVATION, on_observation, loop_qos.CONTROL_SUBSCRIBER)]
        self.tick_period = topics.period_s if topics and not topics.interface.trigger else 0.0
        if self.lean_wait:
            self.lean = LeanWait(node.context, self.subscriptions)
            self.next_tick = time.monotonic() + self.tick_period if self.tick_period else math.inf
        elif self.tick_period:
            self.rate_timer = node.create_timer(self.tick_period, topics.tick)

    def unsubscribe(self) -> None:
        for subscription in self.subscriptions:
            self.node.destroy_subscription(subscription)
        self.subscriptions, self.topics, self.lean, self.next_tick = [], None, None, math.inf
        if self.rate_timer is not None:
            self.node.destroy_timer(self.rate_timer)
            self.rate_timer = None

    def wait(self, longest: float) -> None:
        """Answer what comes (lean_wait, subscribed) until the next rate tick, or `longest` seconds."""
        self.lean.wait(min(longest, max(0.0, self.next_tick - time.monotonic())))

    def tick_if_due(self, now: float) -> None:
        """The interface's rate_hz tick, when monotonic `now` is past it (lean_wait)."""
        if now >= self.next_tick:
            self.topics.tick()
            self.next_tick = max(self.next_tick + self.tick_period, now)
