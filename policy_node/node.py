"""The policy node: answers each Observation with an Action from the trained actor.

The answer echoes the observation's stamp, episode and step, so the sim can match it
and measure the round trip. Inference runs in the subscription callback on one thread
(Policy preallocates its input), and its compute time is measured and published.
The actor is swapped only between two callbacks: a reload (file change or the ~/reload
service) runs on the same thread, so no observation is ever answered by half of each.
What is answered and how is policy_node.answering's (no rclpy); this module wires it to ROS.

With an interface file (`-p interface:=FILE.yaml`) it reads standard topics instead and
publishes a standard command (policy_node.standard_topics). With `managed:=true` it is a
lifecycle node: configure loads, activate subscribes, deactivate unsubscribes.

With `actor_topic:=TOPIC` it also takes the actors a trainer publishes there (trainer
--publish-actor TOPIC: ddpg_ros_msgs/Policy, reliable and transient local, so a node that
starts late gets the newest), each checked as a reload is (policy_node.actor_messages); the
subscription lives from configure to cleanup and is served in slack time, so an actor is
swapped between two answers. `checkpoint` may then be empty: the node answers nothing until
the first valid actor comes, and subscribes to its inputs (observation, or the interface's
topics) only then, active or not: a sim waits for a policy, a node that subscribes to its
observations, and one that started stepping before the actor came counted each unanswered
observation as a deadline miss.

The hot path waits on a lean wait set (ddpg_ros.ros.lean: the observation subscription
only, its handler called directly); checkpoint polls, diagnostics, services, parameters
and garbage collection run in slack time, right after an answer went out or when no
observation came for a while.
"""

from __future__ import annotations

import json
import math
import time

import numpy as np
import torch
from ddpg_ros_msgs.msg import Action, Observation
from ddpg_ros_msgs.msg import Policy as PolicyMessage
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNodeMixin, TransitionCallbackReturn
from rclpy.node import Node
from std_srvs.srv import Trigger

from ddpg_ros.atomic import atomic_write_text
from ddpg_ros.errors import ConfigError, UserInputError
from ddpg_ros.ros import diagnostics, loop_qos, names
from ddpg_ros.interface.file import check_against_actor, load_interface
from ddpg_ros.ros.lean import GcControl, LeanWait
from ddpg_ros.ros.node_main import run_node
from ddpg_ros.ros.parameters import NodeParameters
from policy_node.answering import Answering
from policy_node.parameters import PolicyParameters
from policy_node.standard_topics import StandardTopics


class PolicyNode(LifecycleNodeMixin, Node):
    """A lifecycle node as ros2_control controllers are. managed:=true: the lifecycle services
    (~/change_state, ~/get_state) exist, and a manager (`ros2 lifecycle set`, a launch file)
    configures (load the checkpoint and interface) and activates (answer, command); unmanaged:
    no lifecycle services, configured and activated at start."""

    PARAMETERS_CLASS = PolicyParameters  # what --help lists (node_main.print_usage)

    def __init__(self):
        Node.__init__(self, "policy_node")
        self.parameters = NodeParameters(self, PolicyParameters, apply=self._apply_live)
        if self.params.managed:  # unmanaged, no state machine at all: rcl would advertise its transition_event
            LifecycleNodeMixin.__init__(self, enable_communication_interface=True)
        torch.set_num_threads(1)  # a 256-256 actor gains nothing from more; they would compete with the sim
        self.answering = Answering(self.params, self.get_logger(), lambda: self.get_clock().now().nanoseconds)
        self.standard_topics: StandardTopics | None = None  # while configured with an interface
        self.action_pub = None  # while configured without one
        self.subscriptions_: list = []  # the inputs, while active with an actor
        self.lean: LeanWait | None = None  # while active, with lean_wait
        self.rate_timer = None
        self.tick_period, self.next_tick = 0.0, math.inf  # the interface's rate_hz, while active
        self.actor_topic = _resolved(self, self.params.actor_topic)  # "" when off
        self.actor_subscription = None  # while configured, with actor_topic
        self.configured = self.active = False
        self.gc_control = GcControl(self.params.gc_in_slack)
        self.diag_pub = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, loop_qos.DIAGNOSTICS_QOS)
        self.create_service(Trigger, names.RELOAD, self._on_reload)
        if not self.params.lean_wait:
            if self.params.watch_checkpoint:
                self.create_timer(self.params.watch_period, self.answering.poll_checkpoint)
            self.create_timer(self.params.diagnostics_period, self._publish_diagnostics)
        if not self.params.managed:
            self._configure()  # a bad checkpoint or interface at start-up is fatal: exit 2
        else:
            self.get_logger().info("managed: waiting to be configured (ros2 lifecycle set <node> configure)")

    @property
    def params(self) -> PolicyParameters:
        """The parameters in force: a live change replaces them whole once `_apply_live` took it."""
        return self.parameters.current

    def _apply_live(self, values: PolicyParameters) -> str | None:
        """A `ros2 param set` the checks passed: the reason it is refused, or None (then it is
        `params`). Unconfigured, the values are what the next configure uses."""
        return self.answering.change(values)

    # --- the lifecycle ---------------------------------------------------------------
    def _configure(self) -> None:
        """Load the checkpoint, build the exploration and the standard topics (a UserInputError if
        any fails); subscribe to actor_topic."""
        actor = self.answering.load()
        interface = self.params.interface
        topics = self._make_standard_topics(actor.policy if actor else None) if interface else None
        self.answering.use(actor)
        self.standard_topics = topics
        if not topics:
            self.action_pub = self.create_publisher(Action, names.ACTION, loop_qos.STREAM_PUBLISHER)
        if self.actor_topic:
            self.actor_subscription = self.create_subscription(PolicyMessage, self.actor_topic, self._on_actor,
                                                               loop_qos.ACTOR_QOS)
        self.configured = True
        described = f"; interface {interface}: {_described(topics.interface)}" if topics else ""
        if actor is None:
            self.get_logger().info(f"no checkpoint: waiting for an actor on {self.actor_topic}, answering nothing "
                                   f"until the first valid one comes{described}")
            return
        meta = actor.policy.meta
        self.get_logger().info(
            f"loaded {actor.source} (env {meta.env_id}, obs_dim {meta.obs_dim}, act_dim {meta.act_dim},"
            f" trained {meta.step} steps), exploration={self.params.exploration},"
            f" inference={actor.exploration.backend}" + described
            + (f"; taking actors on {self.actor_topic}" if self.actor_topic else ""))

    def _make_standard_topics(self, policy) -> StandardTopics:
        """The standard topics of the interface file, checked against the actor where there is one
        (InterfaceError; an actor that comes on actor_topic is checked against it as it comes)."""
        interface = load_interface(self.params.interface)
        if policy is not None:
            check_against_actor(interface, policy.meta.obs_dim, policy.meta.act_dim)
        return StandardTopics(self, interface, self.answering)

    def _activate(self) -> None:
        """Answer from now on: subscribe to the inputs now, or, with no actor yet, as the first comes."""
        self.active = True
        if self.answering.actor is not None:
            self._subscribe_inputs()

    def _subscribe_inputs(self) -> None:
        """Subscribe (last, right before answering: with a depth-1 queue, what arrives before
        would be dropped unanswered)."""
        topics = self.standard_topics
        self.subscriptions_ = topics.subscribe() if topics else [self.create_subscription(
            Observation, names.OBSERVATION, self._on_observation, loop_qos.CONTROL_SUBSCRIBER)]
        self.tick_period = topics.period_s if topics and not topics.interface.trigger else 0.0
        if self.params.lean_wait:
            self.lean = LeanWait(self.context, self.subscriptions_)
            self.next_tick = time.monotonic() + self.tick_period if self.tick_period else math.inf
        elif self.tick_period:
            self.rate_timer = self.create_timer(self.tick_period, topics.tick)

    def _deactivate(self) -> str:
        """Stop answering; with an interface, send one safe command. What was done, in words."""
        for subscription in self.subscriptions_:
            self.destroy_subscription(subscription)
        self.subscriptions_, self.lean, self.next_tick, self.active = [], None, math.inf, False
        if self.rate_timer is not None:
            self.destroy_timer(self.rate_timer)
            self.rate_timer = None
        topics = self.standard_topics
        if not topics:
            return "no longer answering observations (the sim's fallback applies)"
        if self.answering.actor is None:
            return "no actor came, so no command was ever sent; none is sent now"
        safe_command = self.params.safe_command
        action = topics.send_safe(safe_command, self.answering.actor.policy.scaler)
        return f"sent one {safe_command} command {np.round(action, 4).tolist()} on {topics.interface.action.topic}"

    def _cleanup(self) -> None:
        if self.standard_topics:
            self.destroy_publisher(self.standard_topics.publisher)
        if self.action_pub:
            self.destroy_publisher(self.action_pub)
        if self.actor_subscription:
            self.destroy_subscription(self.actor_subscription)
        self.answering.use(None)
        self.standard_topics = self.action_pub = self.actor_subscription = None
        self.configured = False

    def on_configure(self, state) -> TransitionCallbackReturn:
        try:
            self._configure()
        except UserInputError as exc:
            self.get_logger().error(f"configure failed, staying unconfigured: {exc}")
            return TransitionCallbackReturn.FAILURE
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state) -> TransitionCallbackReturn:
        self._activate()
        self.get_logger().info("active: " + ("commanding" if self.standard_topics else "answering observations")
                               + ("" if self.subscriptions_ else f" once an actor comes on {self.actor_topic}"))
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        self.get_logger().info("inactive: " + self._deactivate())
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        self._cleanup()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        if self.active:
            self.get_logger().info("shutting down: " + self._deactivate())
        return TransitionCallbackReturn.SUCCESS

    def _state(self) -> str:
        return "active" if self.active else ("inactive" if self.configured else "unconfigured")

    # --- the hot path --------------------------------------------------------------
    def _on_observation(self, msg: Observation) -> None:
        t0 = time.perf_counter()
        answering = self.answering
        action = answering.answer(msg)
        if action is None:
            return
        out = Action()
        out.header = msg.header  # echo stamp (the latency key) and frame_id
        out.episode = msg.episode
        out.step = msg.step
        out.action = action.astype(np.float32).tolist()
        out.policy_version = answering.policy_version
        out.exploratory = answering.actor.exploration.exploratory
        answering.compute.add(time.perf_counter() - t0)
        self.action_pub.publish(out)
        answering.answered += 1

    def _on_actor(self, msg: PolicyMessage) -> None:
        """An actor on actor_topic, served in slack time: in use from the next answer once checked."""
        taken = self.answering.take(msg, self.standard_topics.interface if self.standard_topics else None)
        if taken and self.active and not self.subscriptions_:  # the first: the inputs can be answered now
            self._subscribe_inputs()
            self.get_logger().info("answering from now on: subscribed to "
                                   + ", ".join(s.topic_name for s in self.subscriptions_))

    def _on_reload(self, request, response):
        response.success, response.message = self.answering.reload()
        return response

    # --- statistics ----------------------------------------------------------------
    def statistics(self) -> dict:
        return {"state": self._state(), **self.answering.statistics(),
                "gc_collections": self.gc_control.collections, "gc_max_ms": self.gc_control.max_collect_s * 1e3}

    def _publish_diagnostics(self) -> None:
        answering = self.answering
        silent = answering.check_stale(time.monotonic()) if self.subscriptions_ else None
        s = self.statistics()
        level, message = _condition(s, answering, silent)
        status = diagnostics.status(f"{self.get_fully_qualified_name()}: policy", s["env_id"],
                                    _status_values(s, silent), level, message)
        self.diag_pub.publish(diagnostics.array(self, [status]))

    # --- running -------------------------------------------------------------------
    def run(self, stop) -> None:
        """Answer observations (or act on the interface's inputs) until `stop` (a StopSignal) is set."""
        executor = SingleThreadedExecutor(context=self.context)
        executor.add_node(self)
        if not self.params.managed:
            self._activate()
        housekeeping_period = self.params.housekeeping_period
        if not self.params.lean_wait:
            while not stop:
                executor.spin_once(timeout_sec=housekeeping_period)
            return
        self.gc_control.start()
        now = time.monotonic()
        due = {"housekeeping": now, "watch": now + self.params.watch_period,
               "diagnostics": now + self.params.diagnostics_period}
        while not stop:
            if self.lean is None:  # not answering: services, parameters, lifecycle transitions, actor_topic
                executor.spin_once(timeout_sec=housekeeping_period)
            else:
                # Wake at least every housekeeping period, so slack work runs while nothing comes.
                self.lean.wait(min(housekeeping_period, max(0.0, self.next_tick - time.monotonic())))
            now = time.monotonic()
            if now >= self.next_tick:  # the interface's rate_hz timer
                self.standard_topics.tick()
                self.next_tick = max(self.next_tick + self.tick_period, now)
            self._slack(executor, now, due)

    def _slack(self, executor, now: float, due: dict) -> None:
        """An answer just went out (or nothing came); the next input is a period away. Each
        item runs only when due."""
        params = self.params
        if now >= due["housekeeping"]:
            executor.spin_once(timeout_sec=0.0)  # services, parameters
            due["housekeeping"] = now + params.housekeeping_period
        if params.watch_checkpoint and now >= due["watch"]:
            self.answering.poll_checkpoint()
            due["watch"] = now + params.watch_period
        if now >= due["diagnostics"]:
            self._publish_diagnostics()
            due["diagnostics"] = now + params.diagnostics_period
        self.gc_control.slack(now)

    def close(self) -> None:
        self.gc_control.stop()
        if self.params.stats_file:
            atomic_write_text(self.params.stats_file, json.dumps(self.statistics(), indent=2))


def _resolved(node: Node, topic: str) -> str:
    """`topic` fully qualified in `node`'s namespace ("" stays ""), or ConfigError."""
    try:
        return node.resolve_topic_name(topic) if topic else ""
    except Exception as exc:  # rclpy raises its own InvalidTopicNameException types
        raise ConfigError(f"actor_topic {topic!r} is not a topic name: {str(exc).splitlines()[0]}") from None


def _described(interface) -> str:
    """An interface file's topics in words, for the configure line."""
    inputs = ", ".join(f"{s.topic} ({s.size})" for s in interface.observation)
    when = f"on each {interface.trigger}" if interface.trigger else f"at {interface.rate_hz:g} Hz"
    return f"{inputs} -> {interface.action.topic} ({interface.action.type_name}) {when}"


def _status_values(s: dict, silent: float | None) -> dict:
    """The /diagnostics values of statistics `s`, `silent` seconds after the last input (None: not listening)."""
    values = {k: v for k, v in s.items() if not isinstance(v, dict)}
    for summary in ("compute_us", "inference_us", "skipped"):
        values.update(diagnostics.flatten(summary, s[summary]))
    values["seconds_since_observation"] = -1.0 if silent is None else silent
    return values


def _condition(s: dict, answering: Answering, silent: float | None) -> tuple[int, str]:
    """The /diagnostics level and message of statistics `s`, `silent` seconds after the last input."""
    if s["state"] != "active":
        return diagnostics.OK, s["state"] + (f", waiting for an actor on {s['actor_topic']}"
                                             if s["state"] == "inactive" and answering.actor is None else "")
    if answering.actor is None:
        return diagnostics.WARN, f"waiting for an actor on {s['actor_topic']}: answering nothing"
    if answering.stale:
        return diagnostics.WARN, f"stale input: no observation for {silent:.1f} s"
    if s["last_reload_error"]:
        return diagnostics.WARN, "last reload failed: " + s["last_reload_error"]
    if s["last_actor_error"]:
        return diagnostics.WARN, "last actor refused: " + s["last_actor_error"]
    if answering.not_answered:
        return diagnostics.WARN, f"{answering.not_answered} observations not answered"
    return diagnostics.OK, "ok"


def main(args: list[str] | None = None) -> int:
    return run_node(PolicyNode, args)
