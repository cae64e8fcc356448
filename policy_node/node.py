"""The policy node: answers each Observation with an Action from the trained actor.

The answer echoes the observation's stamp, episode and step, so the sim can match it
and measure the round trip. Inference runs in the subscription callback on one thread
(Policy preallocates its input), and its compute time is measured and published.
The actor is swapped only between two callbacks: a reload (file change or the ~/reload
service) runs on the same thread, so no observation is ever answered by half of each.

With an interface file (`-p interface:=FILE.yaml`) it reads standard topics instead and
publishes a standard command (policy_node.standard_topics). With `managed:=true` it is a
lifecycle node: configure loads, activate subscribes, deactivate unsubscribes.

The hot path waits on a lean wait set (ddpg_ros.ros.lean: the observation subscription
only, its handler called directly); checkpoint polls, diagnostics, services, parameters
and garbage collection run in slack time, right after an answer went out or when no
observation came for a while.
"""

from __future__ import annotations

import json
import math
import time
from collections import Counter
from pathlib import Path

import numpy as np
import torch
from ddpg_ros_msgs.msg import Action, Observation
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNodeMixin, TransitionCallbackReturn
from rclpy.node import Node
from std_srvs.srv import Trigger

from ddpg_ros.atomic import atomic_write_text
from ddpg_ros.ddpg.checkpoint import CheckpointError
from ddpg_ros.errors import ConfigError, UserInputError
from ddpg_ros.ros import diagnostics, loop_qos, names
from ddpg_ros.ros.interface_file import check_against_actor, load_interface
from ddpg_ros.ros.lean import GcControl, LeanWait
from ddpg_ros.ros.node_main import run_node
from ddpg_ros.ros.parameters import NodeParameters
from ddpg_ros.ros.reason_log import ReasonLog
from ddpg_ros.ros.stamps import stamp_ns
from ddpg_ros.ros.standard_messages import NON_FINITE, TERMINAL, TOO_OLD, WRONG_SIZE
from ddpg_ros.ros.stats import Samples
from policy_node.exploration import Exploration
from policy_node.parameters import PARAMETERS, PolicyParameters
from policy_node.reloader import Reloader
from policy_node.standard_topics import StandardTopics

class PolicyNode(LifecycleNodeMixin, Node):
    """A lifecycle node as ros2_control controllers are. managed:=true: the lifecycle services
    (~/change_state, ~/get_state) exist, and a manager (`ros2 lifecycle set`, a launch file)
    configures (load the checkpoint and interface) and activates (answer, command); unmanaged:
    no lifecycle services, configured and activated at start."""

    PARAMETERS = PARAMETERS

    def __init__(self):
        Node.__init__(self, "policy_node")
        self._take_parameters(NodeParameters(self, PolicyParameters, apply=self._apply_live).current)
        LifecycleNodeMixin.__init__(self, enable_communication_interface=self.managed)
        # One thread: a 256-256 actor gains nothing from intra-op threads, and they would
        # compete with the sim for the cores and make the latency tail worse.
        torch.set_num_threads(1)
        self.policy = self.reloader = self.exploration = self.face = self.action_pub = None
        self.policy_version = 0
        self.subscriptions_: list = []
        self.lean: LeanWait | None = None  # while active, with lean_wait
        self.rate_timer = None
        self.tick_period, self.next_tick = 0.0, math.inf  # the interface's rate_hz, while active
        self.warned_env = set()
        self.diag_pub = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, loop_qos.DIAGNOSTICS_QOS)
        self.create_service(Trigger, names.RELOAD, self._on_reload)
        if not self.lean_wait:
            if self.watch:
                self.create_timer(self.watch_period, self._poll_checkpoint)
            self.create_timer(self.diag_period, self._publish_diagnostics)
        self._init_statistics()
        if not self.managed:
            self._configure()  # a bad checkpoint or interface at start-up is fatal: exit 2
        else:
            self.get_logger().info("managed: waiting to be configured (ros2 lifecycle set <node> configure)")

    def _init_statistics(self) -> None:
        self.answered = 0
        self.last_sent, self.last_sent_episode = None, None  # the last action, for actors that take it
        self.last_observation_at: float | None = None  # monotonic
        self.stale = False
        self.stale_episodes = 0  # times the input went stale
        self.skipped = Counter()
        self.skip_log = ReasonLog()
        self.compute = Samples(20_000)    # callback entry to publish, seconds
        self.inference = Samples(20_000)  # the actor (and noise) alone, seconds

    # --- the lifecycle ---------------------------------------------------------------
    def _configure(self) -> None:
        """Load the checkpoint, build the exploration and the face (a UserInputError if any fails)."""
        if not self.checkpoint:
            raise ConfigError("parameter 'checkpoint' is required (-p checkpoint:=/path/actor.safetensors)")
        reloader = Reloader(Path(self.checkpoint).expanduser())
        policy = reloader.load()
        try:
            exploration = self._make_exploration(policy, self.policy_version + 1, self._noise)
        except ValueError as exc:
            raise ConfigError(str(exc)) from exc
        face = self._make_face(policy) if self.interface_file else None
        self.reloader, self.policy, self.exploration, self.face = reloader, policy, exploration, face
        self.policy_version += 1
        if not face:
            self.action_pub = self.create_publisher(Action, names.ACTION, loop_qos.STREAM_PUBLISHER)
        meta = policy.meta
        self.get_logger().info(
            f"loaded {reloader.path} (env {meta.env_id}, obs_dim {meta.obs_dim}, act_dim {meta.act_dim},"
            f" trained {meta.step} steps), exploration={self.exploration_kind}, inference={exploration.backend}"
            + (f"; interface {self.interface_file}: {self._describe_face()}" if face else ""))

    def _activate(self) -> None:
        """Subscribe (last, right before answering: with a depth-1 queue, what arrives before
        would be dropped unanswered)."""
        self.subscriptions_ = self.face.subscribe() if self.face else [self.create_subscription(
            Observation, names.OBSERVATION, self._on_observation, loop_qos.CONTROL_SUBSCRIBER)]
        self.tick_period = self.face.period_s if self.face and not self.face.interface.trigger else 0.0
        if self.lean_wait:
            self.lean = LeanWait(self.context, self.subscriptions_)
            self.next_tick = time.monotonic() + self.tick_period if self.tick_period else math.inf
        elif self.tick_period:
            self.rate_timer = self.create_timer(self.tick_period, self.face.tick)

    def _deactivate(self) -> str:
        """Stop answering; with an interface, send one safe command. What was done, in words."""
        for subscription in self.subscriptions_:
            self.destroy_subscription(subscription)
        self.subscriptions_, self.lean, self.next_tick = [], None, math.inf
        if self.rate_timer is not None:
            self.destroy_timer(self.rate_timer)
            self.rate_timer = None
        if not self.face:
            return "no longer answering observations (the sim's fallback applies)"
        action = self.face.send_safe(self.safe_command, self.policy.scaler)
        return f"sent one {self.safe_command} command {np.round(action, 4).tolist()} on {self.face.interface.action.topic}"

    def _cleanup(self) -> None:
        if self.face:
            self.destroy_publisher(self.face.publisher)
        if self.action_pub:
            self.destroy_publisher(self.action_pub)
        self.policy = self.reloader = self.exploration = self.face = self.action_pub = None

    def on_configure(self, state) -> TransitionCallbackReturn:
        try:
            self._configure()
        except UserInputError as exc:
            self.get_logger().error(f"configure failed, staying unconfigured: {exc}")
            return TransitionCallbackReturn.FAILURE
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state) -> TransitionCallbackReturn:
        self._activate()
        self.get_logger().info("active: " + ("commanding" if self.face else "answering observations"))
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        self.get_logger().info("inactive: " + self._deactivate())
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        self._cleanup()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        if self.subscriptions_:
            self.get_logger().info("shutting down: " + self._deactivate())
        return TransitionCallbackReturn.SUCCESS

    def _state(self) -> str:
        return "active" if self.subscriptions_ else ("inactive" if self.policy else "unconfigured")

    def _take_parameters(self, params: PolicyParameters) -> None:
        """The start-up values, as attributes the hot path reads directly."""
        self.interface_file = params.interface
        self.managed = params.managed
        self.safe_command = params.safe_command
        for name in ("checkpoint", "exploration_sigma", "ou_theta", "seed", "watch_period", "stats_file",
                     "stale_after", "lean_wait", "housekeeping_period"):
            setattr(self, name, getattr(params, name))
        self.exploration_kind = params.exploration
        self.max_age = params.max_observation_age
        self.watch = params.watch_checkpoint
        self.diag_period = params.diagnostics_period
        self.gc_control = GcControl(params.gc_in_slack)

    def _apply_live(self, values: PolicyParameters) -> str | None:
        """A `ros2 param set` the checks passed: a new checkpoint is loaded and a new exploration
        built before anything changes; the reason when either fails (the running ones stay).
        Unconfigured, the values are kept for the next configure."""
        self.safe_command = values.safe_command
        self.max_age = values.max_observation_age
        self.stale_after = values.stale_after
        if self.policy is None:
            self.checkpoint = values.checkpoint
            self.exploration_kind, self.exploration_sigma, self.ou_theta = (
                values.exploration, values.exploration_sigma, values.ou_theta)
            return None
        reloader, policy = self.reloader, self.policy
        if values.checkpoint != self.checkpoint:
            if not values.checkpoint:
                return "checkpoint must name an actor file"
            reloader = Reloader(Path(values.checkpoint).expanduser())
            try:
                policy = reloader.load(current=self.policy)
            except CheckpointError as exc:
                return f"checkpoint not loaded, keeping {self.reloader.path}: {exc}"
        exploration = self.exploration
        noise = (values.exploration, values.exploration_sigma, values.ou_theta)
        version = self.policy_version + (policy is not self.policy)
        if policy is not self.policy or noise != self._noise:
            try:
                exploration = self._make_exploration(policy, version, noise)
            except ValueError as exc:
                return str(exc)
        if policy is not self.policy:
            self.reloader, self.policy, self.policy_version = reloader, policy, version
            self.get_logger().info(f"policy version {version} from {reloader.path}")
        self.exploration = exploration
        self.exploration_kind, self.exploration_sigma, self.ou_theta = noise
        self.checkpoint = values.checkpoint
        return None

    def _make_face(self, policy) -> StandardTopics:
        """The standard-message face of an interface file, checked against the actor (InterfaceError)."""
        interface = load_interface(self.interface_file)
        check_against_actor(interface, policy.meta.obs_dim, policy.meta.act_dim)
        return StandardTopics(self, interface, self._act, self._skip, self.compute)

    def _describe_face(self) -> str:
        interface = self.face.interface
        inputs = ", ".join(f"{s.topic} ({s.size})" for s in interface.observation)
        when = f"on each {interface.trigger}" if interface.trigger else f"at {interface.rate_hz:g} Hz"
        return f"{inputs} -> {interface.action.topic} ({interface.action.type_name}) {when}"

    @property
    def _noise(self) -> tuple[str, float, float]:
        """The running exploration's (kind, sigma, ou_theta)."""
        return self.exploration_kind, self.exploration_sigma, self.ou_theta

    def _make_exploration(self, policy, version: int, noise: tuple[str, float, float]) -> Exploration:
        """Exploration with `policy`, its noise seeded per policy version (ValueError for a bad noise)."""
        kind, sigma, ou_theta = noise
        return Exploration(kind, sigma, policy, seed=self.seed + version, ou_theta=ou_theta)

    # --- the hot path --------------------------------------------------------------
    def _skip(self, reason: str, text: str) -> None:
        self.skipped[reason] += 1
        if reason == TERMINAL:
            return
        more = self.skip_log.due(reason, time.monotonic())
        if more is not None:
            self.get_logger().error(text + ReasonLog.since(more))

    def _on_observation(self, msg: Observation) -> None:
        t0 = time.perf_counter()
        self.last_observation_at = time.monotonic()
        if msg.terminated or msg.truncated:
            self.skipped[TERMINAL] += 1
            return
        if self.max_age > 0:
            age = (self.get_clock().now().nanoseconds - stamp_ns(msg.header.stamp)) * 1e-9
            if age > self.max_age:
                hint = ""
                if abs(age) > 1e6:  # decades: stamps and this clock are not the same time base
                    hint = " (does the sim publish simulated time? then set use_sim_time:=true here)"
                self._skip(TOO_OLD, f"observation episode {msg.episode} step {msg.step} is {age:.3f} s old "
                           f"(max_observation_age {self.max_age} s): not answered{hint}")
                return
        obs = np.frombuffer(msg.observation, dtype=np.float32)
        meta = self.policy.meta
        if obs.shape[0] != meta.obs_dim:
            self._skip(WRONG_SIZE, f"observation from {msg.header.frame_id!r} has {obs.shape[0]} values, the actor "
                       f"({meta.env_id}, {self.reloader.path}) expects {meta.obs_dim}: not answered")
            return
        if not np.all(np.isfinite(obs)):
            self._skip(NON_FINITE, f"observation episode {msg.episode} step {msg.step} has NaN/inf: not answered")
            return
        if msg.header.frame_id != meta.env_id and msg.header.frame_id not in self.warned_env:
            self.warned_env.add(msg.header.frame_id)
            self.get_logger().warning(f"observations come from {msg.header.frame_id!r}, the actor was trained "
                                      f"on {meta.env_id!r}; answering since the sizes match")
        action = self._act(obs, None, msg.episode)
        out = Action()
        out.header = msg.header  # echo stamp (the latency key) and frame_id
        out.episode = msg.episode
        out.step = msg.step
        out.action = action.astype(np.float32).tolist()
        out.policy_version = self.policy_version
        out.exploratory = self.exploration.exploratory
        self.compute.add(time.perf_counter() - t0)
        self.action_pub.publish(out)
        self.answered += 1

    def _act(self, obs: np.ndarray, scaler=None, episode: int = 0) -> np.ndarray:
        """The action for `obs` in env units: the checkpoint's bounds, or `scaler`'s (an interface's).
        An actor that takes its last action gets the one sent last in this episode (zero at its
        start), as envs.LastActionInObservation composes it in training."""
        t0 = time.perf_counter()
        if self.policy.meta.config.last_action_in_observation:
            if episode != self.last_sent_episode:
                self.last_sent, self.last_sent_episode = np.zeros(self.policy.meta.act_dim), episode
            obs = np.concatenate([obs, self.last_sent]).astype(np.float32)
        normalised = self.exploration(obs, episode)
        self.last_sent = np.clip(normalised, -1.0, 1.0)
        action = (scaler or self.policy.scaler).to_env(normalised)
        self.inference.add(time.perf_counter() - t0)
        return action

    # --- reloading -----------------------------------------------------------------
    def _reload(self) -> tuple[bool, str]:
        if self.policy is None:
            return False, "not configured: the checkpoint is loaded at configure"
        try:
            new = self.reloader.load(current=self.policy)
        except CheckpointError as exc:
            text = f"reload failed, keeping policy version {self.policy_version}: {exc}"
            self.get_logger().error(text)
            return False, text
        self.policy = new
        self.policy_version += 1
        self.exploration = self._make_exploration(new, self.policy_version, self._noise)
        text = (f"policy version {self.policy_version} from {self.reloader.path} "
                f"(trained {new.meta.step} steps, loaded in {self.reloader.last_load_ms:.1f} ms)")
        self.get_logger().info(text)
        return True, text

    def _poll_checkpoint(self) -> None:
        if self.reloader is not None and self.reloader.changed():
            self._reload()

    def _on_reload(self, request, response):
        response.success, response.message = self._reload()
        return response

    # --- statistics ----------------------------------------------------------------
    def statistics(self) -> dict:
        reloader, configured = self.reloader, self.policy is not None
        return {
            "state": self._state(), "env_id": self.policy.meta.env_id if configured else "",
            "checkpoint": str(reloader.path) if reloader else self.checkpoint,
            "policy_version": self.policy_version, "answered": self.face.commands if self.face else self.answered,
            "skipped": dict(self.skipped), "reloads": max(0, reloader.loads - 1) if reloader else 0,
            "stale_episodes": self.stale_episodes,
            "reload_failures": reloader.failures if reloader else 0,
            "last_reload_error": reloader.last_error if reloader else "",
            "exploration": self.exploration_kind,
            "inference_backend": self.exploration.backend if configured else "",
            "compute_us": self.compute.summary(1e6), "inference_us": self.inference.summary(1e6),
            "gc_collections": self.gc_control.collections, "gc_max_ms": self.gc_control.max_collect_s * 1e3,
        }

    def _check_stale(self) -> float | None:
        """Seconds since the last observation (None before the first); logs going stale and back."""
        last = self.face.last_input_at if self.face else self.last_observation_at
        if last is None or not self.subscriptions_:
            return None
        silent = time.monotonic() - last
        if silent > self.stale_after and not self.stale:
            self.stale = True
            self.stale_episodes += 1
            self.get_logger().warning(f"stale input: no observation for {silent:.1f} s (is the sim running?)")
        elif silent <= self.stale_after and self.stale:
            self.stale = False
            self.get_logger().info("observations again: input no longer stale")
        return silent

    def _publish_diagnostics(self) -> None:
        silent = self._check_stale()
        s = self.statistics()
        values = {k: v for k, v in s.items() if not isinstance(v, dict)}
        values.update(diagnostics.flatten("compute_us", s["compute_us"]))
        values.update(diagnostics.flatten("inference_us", s["inference_us"]))
        values.update(diagnostics.flatten("skipped", s["skipped"]))
        bad = sum(v for k, v in self.skipped.items() if k != TERMINAL)
        values["seconds_since_observation"] = -1.0 if silent is None else silent
        level, message = diagnostics.OK, "ok"
        if s["state"] != "active":
            message = s["state"]
        elif self.stale:
            level, message = diagnostics.WARN, f"stale input: no observation for {silent:.1f} s"
        elif s["last_reload_error"]:
            level, message = diagnostics.WARN, "last reload failed: " + s["last_reload_error"]
        elif bad:
            level, message = diagnostics.WARN, f"{bad} observations not answered"
        status = diagnostics.status(f"{self.get_fully_qualified_name()}: policy", s["env_id"], values, level, message)
        self.diag_pub.publish(diagnostics.array(self, [status]))

    # --- running -------------------------------------------------------------------
    def run(self, stop) -> None:
        """Answer observations (or act on the interface's inputs) until `stop` (a StopSignal) is set."""
        executor = SingleThreadedExecutor(context=self.context)
        executor.add_node(self)
        if not self.managed:
            self._activate()
        if not self.lean_wait:
            while not stop:
                executor.spin_once(timeout_sec=self.housekeeping_period)
            return
        self.gc_control.start()
        now = time.monotonic()
        due = {"housekeeping": now, "watch": now + self.watch_period, "diagnostics": now + self.diag_period}
        while not stop:
            if self.lean is None:  # not active: only services, parameters and lifecycle transitions
                executor.spin_once(timeout_sec=self.housekeeping_period)
            else:
                # Wake at least every housekeeping period, so slack work runs while nothing comes.
                self.lean.wait(min(self.housekeeping_period, max(0.0, self.next_tick - time.monotonic())))
            now = time.monotonic()
            if now >= self.next_tick:  # the interface's rate_hz timer
                self.face.tick()
                self.next_tick = max(self.next_tick + self.tick_period, now)
            self._slack(executor, now, due)

    def _slack(self, executor, now: float, due: dict) -> None:
        """An answer just went out (or nothing came); the next input is a period away. Each
        item runs only when due."""
        if now >= due["housekeeping"]:
            executor.spin_once(timeout_sec=0.0)  # services, parameters
            due["housekeeping"] = now + self.housekeeping_period
        if self.watch and now >= due["watch"]:
            self._poll_checkpoint()
            due["watch"] = now + self.watch_period
        if now >= due["diagnostics"]:
            self._publish_diagnostics()
            due["diagnostics"] = now + self.diag_period
        self.gc_control.slack(now)

    def close(self) -> None:
        self.gc_control.stop()
        if self.stats_file:
            atomic_write_text(self.stats_file, json.dumps(self.statistics(), indent=2))


def main(args: list[str] | None = None) -> int:
    return run_node(PolicyNode, args)
