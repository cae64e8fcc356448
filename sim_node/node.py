"""The simulator node: steps a gymnasium environment and publishes what it sees.

The loop itself (episodes, the tick, the action gate, fallback and drops, the realtime and
lockstep schedules, statistics) is sim_node/loop.py's SimLoop, with no ROS in it; this node
wires it to topics, the ~/reset service and parameters, waits for its peers, and writes its
files at close.

One thread runs everything: the loop waits for actions on a lean wait set
(ddpg_ros.ros.lean: the action subscription only, its handler called directly) until the
next deadline, then steps; services and parameters are served by the executor in slack
time (once the current step is answered), and so are diagnostics and garbage collection.
Keeping the step and the callbacks on one thread means no locks and no action can change
under a step.

realtime: a tick every 1/rate_hz seconds. The tick applies the action that answers the
    current observation, steps the physics and publishes the next observation. No valid
    answer by the tick is a deadline miss: counted, and the fallback (hold | zero) applies;
    the observation it leads to says so (fallback_action), so recordings stay true.
lockstep: steps as soon as the valid answer arrives, or after action_timeout with the
    fallback: as fast as the policy answers, for data collection.

Perturbations for robustness tests (obs_noise, inject_delay_ms: ddpg_ros.perturbation's
PerturbedEnv around the env; drop_rate: a valid answer dropped, so the fallback applies and
the observation says so) are parameters, live like the rate, and so are the whole-model scales
(mass_scale, friction_scale, gain_scale: ddpg_ros.randomization's ModelScale).

Latency is measured here, on this process's monotonic clock: from publishing observation
t to receiving the action that echoes its stamp.
"""

from __future__ import annotations

import io
import json
import time

import numpy as np
from ddpg_ros_msgs.msg import Action
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from ddpg_ros.atomic import atomic_write_bytes, atomic_write_text
from ddpg_ros.envs import env_identity
from ddpg_ros.errors import ConfigError
from ddpg_ros.joints import MujocoJoints
from ddpg_ros.ros import diagnostics, discovery, loop_qos, names
from ddpg_ros.ros.lean import GcControl, LeanWait
from ddpg_ros.ros.node_main import run_node
from ddpg_ros.ros.parameters import NodeParameters
from ddpg_ros.ros.stamps import stamp_ns
from sim_node import peers
from sim_node.loop import SimLoop
from sim_node.parameters import SimParameters
from sim_node.publishers import LoopPublishers, SensorPublishers
from sim_node.sim_env import make_sim_env


def _names(nodes: set[str]) -> str:
    return ", ".join(sorted(nodes)) or "-"


class SimNode(Node):
    PARAMETERS_CLASS = SimParameters  # what --help lists (node_main.print_usage)

    def __init__(self):
        super().__init__("sim_node")
        self.parameters = NodeParameters(self, SimParameters, apply=self._apply_live)
        params = self.params
        env = make_sim_env(params)
        ros2_control = params.interface == "ros2_control"
        joints = MujocoJoints.of_env(env) if params.publish_joint_states or ros2_control else None
        sensors = SensorPublishers.of_env(self, env) if joints else None  # a task's, out with each joint_states
        self.loop_publishers = LoopPublishers(self, params, env_identity(env, params.env_id)[0], joints, sensors)
        self.loop = SimLoop(env, params, self.loop_publishers, self.get_logger())
        if ros2_control and joints is None:
            raise ConfigError(f"{params.env_id} is not a MuJoCo env: interface ros2_control needs joints to publish")
        self.gc_control = GcControl(params.gc_in_slack)
        self._create_endpoints()
        self.next_diag = self.next_housekeeping = 0.0  # monotonic times, set when the loop starts
        self.get_logger().info(
            self.loop.describe() + (f" joints={len(joints.names)}" if joints else "")
            + (f" sensors={len(sensors.outputs)}" if sensors else "") + f"; {discovery.describe()}")

    @property
    def params(self) -> SimParameters:
        return self.parameters.current

    def _apply_live(self, new: SimParameters) -> str | None:
        """A `ros2 param set` the checks passed: applied from the next tick, or the reason it is not."""
        return self.loop.set_params(new)

    def _create_endpoints(self) -> None:
        self.diag_pub = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, loop_qos.DIAGNOSTICS_QOS)
        # ros2_control: joint_states (a task's sensors/<name> just before it) out at each step,
        # forward_command_controller's commands in
        if self.loop_publishers.ros2_control:
            self.action_sub = self.create_subscription(Float64MultiArray, names.COMMANDS, self._on_command,
                                                       loop_qos.ACTION_GATE_SUBSCRIBER)
        else:
            self.action_sub = self.create_subscription(Action, names.ACTION, self._on_action,
                                                       loop_qos.ACTION_GATE_SUBSCRIBER)
        self.create_service(Trigger, names.RESET, self._on_reset)
        self.executor_ = SingleThreadedExecutor(context=self.context)
        self.executor_.add_node(self)
        self.lean = LeanWait(self.context, [self.action_sub])
        own_loop = diagnostics.loop_namespace(self.resolve_topic_name(names.OBSERVATION))
        self.recorder_reports = (peers.RecorderReports(self, own_loop)
                                 if self.params.wait_for_policy and self.params.wait_for_recorder else None)

    # --- callbacks -----------------------------------------------------------------
    def _on_action(self, msg: Action) -> None:
        received = time.monotonic()
        self.loop.on_action((msg.episode, msg.step, stamp_ns(msg.header.stamp)), msg.action, received)

    def _on_command(self, msg: Float64MultiArray) -> None:
        self.loop.on_command(msg.data, time.monotonic())

    def _on_reset(self, request, response):
        response.success = True
        response.message = f"episode {self.loop.request_reset()} starts at the next step"
        return response

    # --- waiting for peers ---------------------------------------------------------
    def _ready(self) -> tuple[bool, str]:
        """Whether the loop may start, and what it waits for (or found)."""
        state_pub, wait_for_recorder = self.loop_publishers.state, self.params.wait_for_recorder
        subscribers = state_pub.get_subscription_count()
        answerers = self.action_sub.get_publisher_count()
        state, answer = state_pub.topic_name, self.action_sub.topic_name
        answering, recording = peers.policies_and_recorders(self, state, answer)
        wanted = f"a policy: a node that subscribes to '{state}' and publishes '{answer}'"
        recorders_ready = set()
        if wait_for_recorder:
            wanted += "; and a recorder: another node that subscribes to both, matched to both publishers"
            recorders_ready = self.recorder_reports.ready(recording)
        found = (f"{subscribers} {state} subscribers, {answerers} {answer} publishers; "
                 f"policy {_names(answering)}, recorder {_names(recording)} (ready: {_names(recorders_ready)})")
        # Matched endpoints (not just graph entries): the counts are of our own matched peers.
        needed = max(self.params.min_subscribers, 2 if wait_for_recorder else 1)
        ready = (subscribers >= needed and answerers > 0 and bool(answering)
                 and (bool(recorders_ready) or not wait_for_recorder))
        return ready, (found if ready else f"waiting for {wanted} ({found} so far)")

    def _wait_for_policy(self, stop) -> None:
        """Wait until a policy (and a recorder, if asked) is matched, so no first observation is lost."""
        last_log = 0.0
        while not stop:
            ready, text = self._ready()
            if ready:
                self.get_logger().info(f"starting the loop: {text}")
                # A moment more: the peer may still be matching our writer when we see its reader.
                end = time.monotonic() + 0.5
                while time.monotonic() < end:
                    self.executor_.spin_once(timeout_sec=end - time.monotonic())
                if self.recorder_reports:
                    self.recorder_reports.close()
                return
            if time.monotonic() - last_log > 5.0:
                self.get_logger().info(text + " (wait_for_policy:=false starts without one)")
                last_log = time.monotonic()
            self.executor_.spin_once(timeout_sec=0.05)

    # --- the loop ------------------------------------------------------------------
    def _wait(self, timeout: float) -> None:
        """Wait for an action (or anything else, without the lean wait) up to `timeout` s, and never
        past the next housekeeping: services and parameters are served then, however far off the
        next tick is."""
        timeout = min(timeout, self.params.housekeeping_period)
        if self.params.lean_wait:
            self.lean.wait(timeout)
        else:
            self.executor_.spin_once(timeout_sec=timeout)

    def _slack(self, now: float) -> bool:
        """What can wait for slack time: services and parameters, diagnostics, garbage
        collection. True when something ran (the loop then looks at its state again)."""
        ran = self.loop_publishers.flush_joint_states()
        if self.params.lean_wait and now >= self.next_housekeeping:
            self.executor_.spin_once(timeout_sec=0.0)  # may apply a live parameter change
            self.next_housekeeping = now + self.params.housekeeping_period
            ran = True
        if now >= self.next_diag:
            self._publish_diagnostics()
            self.next_diag = now + self.params.diagnostics_period
            ran = True
        collections = self.gc_control.collections
        self.gc_control.slack(now)
        return ran or self.gc_control.collections != collections

    def run(self, stop) -> None:
        """Step the env until max_steps or until `stop` (a StopSignal) is set."""
        if self.params.wait_for_policy:
            self._wait_for_policy(stop)
            if stop:  # stopped while waiting: nothing was published, nothing to step
                return
        self.gc_control.start()
        now = time.monotonic()
        self.next_diag = now + self.params.diagnostics_period
        self.next_housekeeping = now + self.params.housekeeping_period
        loop = self.loop
        loop.start()
        while not stop and not loop.done():
            now = time.monotonic()
            waiting = loop.advance(now)
            if waiting is None:  # it ticked: look at the new state at once
                continue
            wake, slack = waiting
            if slack and self._slack(now):
                continue
            self._wait(max(0.0, wake - now))
        self.loop_publishers.flush_joint_states()
        self._publish_diagnostics()

    # --- statistics ----------------------------------------------------------------
    def statistics(self) -> dict:
        return {**self.loop.statistics(),
                "gc_collections": self.gc_control.collections, "gc_max_ms": self.gc_control.max_collect_s * 1e3,
                "parameter_changes_refused": self.parameters.refused}

    def _publish_diagnostics(self) -> None:
        s = self.statistics()
        values = {k: v for k, v in s.items() if not isinstance(v, (dict, list))}
        values.update(diagnostics.flatten("latency_ms", s["latency_ms"]))
        for summary in ("tick_lateness_ms", "physics_us", "publish_us"):
            values.update(diagnostics.flatten(summary, s[summary]))
        values.update(diagnostics.flatten("rejected", s["rejected"]))
        values.update(s["model_scale"])
        randomize = s["randomize"]
        # The section and the episode's draw, compact: a few hundred bytes a second (HalfCheetah, every key).
        values["randomize"] = json.dumps(randomize["section"], separators=(",", ":")) if randomize else "off"
        if randomize and randomize["episodes"]:
            values["randomize_draw"] = json.dumps(randomize["episodes"][-1], separators=(",", ":"))
        values["episode"], values["step"] = self.loop.current_step()
        level = diagnostics.OK
        message = "ok"
        ticks, misses = s["ticks"], s["deadline_misses"]
        if ticks and misses > 0.05 * ticks:
            level, message = diagnostics.WARN, f"{misses} deadline misses in {ticks} ticks"
        status = diagnostics.status(f"{self.get_fully_qualified_name()}: loop", self.params.env_id,
                                    values, level, message)
        self.diag_pub.publish(diagnostics.array(self, [status]))

    def close(self) -> None:
        self.gc_control.stop()
        if self.params.latency_file:
            buffer = io.BytesIO()
            np.save(buffer, self.loop.latencies())
            atomic_write_bytes(self.params.latency_file, buffer.getvalue())
        if self.params.stats_file:
            atomic_write_text(self.params.stats_file, json.dumps(self.statistics(), indent=2))
        s = self.statistics()
        self.get_logger().info(
            f"stopped after {s['steps']} steps, {s['episodes']} episodes: rate {s['achieved_rate_hz']:.2f} Hz, "
            f"misses {s['deadline_misses']}" + (f", dropped {s['dropped']}" if s["dropped"] else "")
            + f", rejected {s['rejected']}, latency ms {s['latency_ms']}")
        self.loop.close()
        # Now, while the context lives: left to the garbage collector after rclpy.shutdown, the
        # executor's __del__ destroys its SIGINT guard condition a second time and prints an
        # InvalidHandle traceback (rclpy 7.1.6, on a Ctrl-C under `ros2 launch`).
        self.executor_.shutdown(timeout_sec=0)


def main(args: list[str] | None = None) -> int:
    return run_node(SimNode, args)
