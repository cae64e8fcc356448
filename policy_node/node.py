"""The policy node: answers each Observation with an Action from the trained actor.

The answer echoes the observation's stamp, episode and step, so the sim can match it
and measure the round trip. Inference runs in the subscription callback on one thread
(Policy preallocates its input), and its compute time is measured and published.
The actor is swapped only between two callbacks: a reload (file change or the ~/reload
service) runs on the same thread, so no observation is ever answered by half of each.
The actor in use is policy_node.actor_keeper's and the reply to each input
policy_node.responder's (neither imports rclpy); this module wires them to ROS.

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
from ddpg_ros.ros.lean import GcControl
from ddpg_ros.ros.node_main import run_node
from ddpg_ros.ros.parameters import NodeParameters
from policy_node.actor_keeper import Actor, ActorKeeper
from policy_node.inputs import Inputs
from policy_node.parameters import PolicyParameters
from policy_node.responder import Responder
from policy_node.slack import SlackWork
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
        self.actor_keeper = ActorKeeper(self.params, self.get_logger())
        self.responder = Responder(self.actor_keeper, self.get_logger(), lambda: self.get_clock().now().nanoseconds)
        self.standard_topics: StandardTopics | None = None  # while configured with an interface
        self.action_pub = None  # while configured without one
        self.inputs = Inputs(self, self.params.lean_wait)  # subscribed while active with an actor
        self.actor_topic = _resolved(self, self.params.actor_topic)  # "" when off
        self.actor_subscription = None  # while configured, with actor_topic
        self.configured = self.active = False
        self.gc_control = GcControl(self.params.gc_in_slack)
        self.diag_pub = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, loop_qos.DIAGNOSTICS_QOS)
        self.create_service(Trigger, names.RELOAD, self._on_reload)
        if not self.params.lean_wait:
            if self.params.watch_checkpoint:
                self.create_timer(self.params.watch_period, self.actor_keeper.poll_checkpoint)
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
        return self.actor_keeper.change(values)

    # --- the lifecycle ---------------------------------------------------------------
    def _configure(self) -> None:
        """Load the checkpoint, build the exploration and the standard topics (a UserInputError if
        any fails); subscribe to actor_topic."""
        actor = self.actor_keeper.load()
        interface = self.params.interface
        topics = StandardTopics.from_file(self, interface, actor.policy if actor else None,
                                          self.responder) if interface else None
        self.actor_keeper.use(actor)
        self.standard_topics = topics
        if not topics:
            self.action_pub = self.create_publisher(Action, names.ACTION, loop_qos.STREAM_PUBLISHER)
        if self.actor_topic:
            self.actor_subscription = self.create_subscription(PolicyMessage, self.actor_topic, self._on_actor,
                                                               loop_qos.ACTOR_QOS)
        self.configured = True
        self.get_logger().info(_configured(actor, self.params, topics, self.actor_topic))

    def _activate(self) -> None:
        """Answer from now on: subscribe to the inputs now, or, with no actor yet, as the first comes."""
        self.active = True
        if self.actor_keeper.actor is not None:
            self.inputs.subscribe(self.standard_topics, self._on_observation)

    def _deactivate(self) -> str:
        """Stop answering; with an interface, send one safe command. What was done, in words."""
        self.inputs.unsubscribe()
        self.active = False
        topics = self.standard_topics
        if not topics:
            return "no longer answering observations (the sim's fallback applies)"
        if self.actor_keeper.actor is None:
            return "no actor came, so no command was ever sent; none is sent now"
        safe_command = self.params.safe_command
        act_dim = self.actor_keeper.actor.policy.meta.act_dim
        action = topics.send_safe(safe_command, self.responder.local_scaler(), act_dim)
        return f"sent one {safe_command} command {np.round(action, 4).tolist()} on {topics.interface.action.topic}"

    def _cleanup(self) -> None:
        if self.standard_topics:
            self.destroy_publisher(self.standard_topics.publisher)
        if self.action_pub:
            self.destroy_publisher(self.action_pub)
        if self.actor_subscription:
            self.destroy_subscription(self.actor_subscription)
        self.actor_keeper.use(None)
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
                               + ("" if self.inputs.listening else f" once an actor comes on {self.actor_topic}"))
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
        reply = self.responder.respond(msg)
        if reply is None:
            return
        out = Action()
        out.header = msg.header  # echo stamp (the latency key) and frame_id
        out.episode, out.step = msg.episode, msg.step
        out.action = reply.action.astype(np.float32).tolist()
        out.policy_version, out.exploratory = reply.version, reply.exploratory
        self.action_pub.publish(out)

    def _on_actor(self, msg: PolicyMessage) -> None:
        """An actor on actor_topic, served in slack time: in use from the next answer once checked."""
        taken = self.actor_keeper.take(msg, self.standard_topics.interface if self.standard_topics else None)
        if taken:
            self.responder.local_scaler()  # its bounds checked (an env made) in slack time, not in the next answer
        if taken and self.active and not self.inputs.listening:  # the first: the inputs can be answered now
            self.inputs.subscribe(self.standard_topics, self._on_observation)
            self.get_logger().info("answering from now on: subscribed to "
                                   + ", ".join(s.topic_name for s in self.inputs.subscriptions))

    def _on_reload(self, request, response):
        response.success, response.message = self.actor_keeper.reload()
        return response

    # --- statistics ----------------------------------------------------------------
    def statistics(self) -> dict:
        return {"state": self._state(), **self.actor_keeper.statistics(), **self.responder.statistics(),
                "gc_collections": self.gc_control.collections, "gc_max_ms": self.gc_control.max_collect_s * 1e3,
                "parameter_changes_refused": self.parameters.refused}

    def _publish_diagnostics(self) -> None:
        responder = self.responder
        silent = responder.check_stale(time.monotonic()) if self.inputs.listening else None
        s = self.statistics()
        level, message = _condition(s, responder, self.actor_keeper.actor is not None, silent)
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
        slack = SlackWork(self.params, executor, self.actor_keeper, self._publish_diagnostics, self.gc_control,
                          time.monotonic())
        inputs = self.inputs
        while not stop:
            if inputs.lean is None:  # not answering: services, parameters, lifecycle transitions, actor_topic
                executor.spin_once(timeout_sec=housekeeping_period)
            else:
                # Wake at least every housekeeping period, so slack work runs while nothing comes.
                inputs.wait(housekeeping_period)
            now = time.monotonic()
            inputs.tick_if_due(now)
            slack.run(now)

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


def _configured(actor: Actor | None, params: PolicyParameters, topics: StandardTopics | None,
                actor_topic: str) -> str:
    """The configure line: the actor loaded (or the wait for one), the interface and actor_topic."""
    described = f"; interface {params.interface}: {_described(topics.interface)}" if topics else ""
    if actor is None:
        return (f"no checkpoint: waiting for an actor on {actor_topic}, answering nothing "
                f"until the first valid one comes{described}")
    meta = actor.policy.meta
    return (f"loaded {actor.source} (env {meta.env_id}, obs_dim {meta.obs_dim}, act_dim {meta.act_dim},"
            f" trained {meta.step} steps), exploration={params.exploration},"
            f" inference={actor.exploration.backend}" + described
            + (f"; taking actors on {actor_topic}" if actor_topic else ""))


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


def _condition(s: dict, responder: Responder, has_actor: bool, silent: float | None) -> tuple[int, str]:
    """The /diagnostics level and message of statistics `s`, `silent` seconds after the last input."""
    if s["state"] != "active":
        return diagnostics.OK, s["state"] + (f", waiting for an actor on {s['actor_topic']}"
                                             if s["state"] == "inactive" and not has_actor else "")
    if not has_actor:
        return diagnostics.WARN, f"waiting for an actor on {s['actor_topic']}: answering nothing"
    if responder.stale:
        return diagnostics.WARN, f"stale input: no observation for {silent:.1f} s"
    if s["last_reload_error"]:
        return diagnostics.WARN, "last reload failed: " + s["last_reload_error"]
    if s["last_actor_error"]:
        return diagnostics.WARN, "last actor refused: " + s["last_actor_error"]
    if responder.not_answered:
        return diagnostics.WARN, f"{responder.not_answered} observations not answered"
    return diagnostics.OK, "ok"


def main(args: list[str] | None = None) -> int:
    torch.set_num_threads(1)  # a 256-256 actor gains nothing from more; they would compete with the sim
    return run_node(PolicyNode, args)
