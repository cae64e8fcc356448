"""The policy node: answers each Observation with an Action from the trained actor.

The answer echoes the observation's stamp, episode and step, so the sim can match it
and measure the round trip. Inference runs in the subscription callback on one thread
(Policy preallocates its input), and its compute time is measured and published.
The actor is swapped only between two callbacks: a reload (file change or the ~/reload
service) runs on the same thread, so no observation is ever answered by half of each.

The hot path waits on a lean wait set (ddpg_ros.ros.lean: the observation subscription
only, its handler called directly); checkpoint polls, diagnostics, services, parameters
and garbage collection run in slack time, right after an answer went out or when no
observation came for a while.
"""

from __future__ import annotations

import json
import time
from collections import Counter
from pathlib import Path

import numpy as np
import torch
from ddpg_ros_msgs.msg import Action, Observation
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_srvs.srv import Trigger

from ddpg_ros.atomic import atomic_write_text
from ddpg_ros.checkpoint import CheckpointError
from ddpg_ros.ros import diagnostics, names, qos
from ddpg_ros.ros.lean import GcControl, LeanWait
from ddpg_ros.ros.node_main import ConfigError, run_node
from ddpg_ros.ros.parameters import NodeParameters
from ddpg_ros.ros.stamps import stamp_ns
from ddpg_ros.ros.stats import Samples
from policy_node.exploration import Exploration
from policy_node.parameters import PARAMETERS
from policy_node.reloader import Reloader

# Reasons an observation is not answered, as counted and shown on /diagnostics.
WRONG_SIZE = "wrong_size"
NON_FINITE = "non_finite"
TOO_OLD = "too_old"
TERMINAL = "terminal"  # nothing to act on: the sim resets next


class PolicyNode(Node):
    PARAMETERS = PARAMETERS

    def __init__(self):
        super().__init__("policy_node")
        self._take_parameters(NodeParameters(self, PARAMETERS, apply=self._apply_live))
        if not self.checkpoint:
            raise ConfigError("parameter 'checkpoint' is required (-p checkpoint:=/path/actor.safetensors)")

        # One thread: a 256-256 actor gains nothing from intra-op threads, and they would
        # compete with the sim for the cores and make the latency tail worse.
        torch.set_num_threads(1)
        self.reloader = Reloader(Path(self.checkpoint).expanduser())
        self.policy = self.reloader.load()  # a bad file at start-up is fatal: CheckpointError
        self.policy_version = 1
        try:
            self.exploration = self._make_exploration(self.policy, self.policy_version, self._noise)
        except ValueError as exc:
            raise ConfigError(str(exc)) from exc
        self.warned_env = set()

        self.action_pub = self.create_publisher(Action, names.ACTION, qos.STREAM_PUBLISHER)
        self.diag_pub = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, qos.DIAGNOSTICS_QOS)
        self.create_service(Trigger, names.RELOAD, self._on_reload)
        if not self.lean_wait:
            if self.watch:
                self.create_timer(self.watch_period, self._poll_checkpoint)
            self.create_timer(self.diag_period, self._publish_diagnostics)

        self.answered = 0
        self.last_observation_at: float | None = None  # monotonic
        self.stale = False
        self.stale_episodes = 0  # times the input went stale
        self.skipped = Counter()
        self.compute = Samples(20_000)    # callback entry to publish, seconds
        self.inference = Samples(20_000)  # the actor (and noise) alone, seconds
        meta = self.policy.meta
        self.get_logger().info(
            f"loaded {self.reloader.path} (env {meta.env_id}, obs_dim {meta.obs_dim}, act_dim {meta.act_dim},"
            f" trained {meta.step} steps), exploration={self.exploration_kind},"
            f" inference={self.exploration.backend}")

    def _take_parameters(self, params: NodeParameters) -> None:
        """The start-up values, as attributes the hot path reads directly."""
        for name in ("checkpoint", "exploration_sigma", "ou_theta", "seed", "watch_period", "stats_file",
                     "stale_after", "lean_wait", "housekeeping_period"):
            setattr(self, name, params[name])
        self.exploration_kind = params["exploration"]
        self.max_age = params["max_observation_age"]
        self.watch = params["watch_checkpoint"]
        self.diag_period = params["diagnostics_period"]
        self.gc_control = GcControl(params["gc_in_slack"])

    def _apply_live(self, values: dict) -> str | None:
        """A `ros2 param set` the checks passed: a new checkpoint is loaded and a new exploration
        built before anything changes; the reason when either fails (the running ones stay)."""
        reloader, policy = self.reloader, self.policy
        if values["checkpoint"] != self.checkpoint:
            if not values["checkpoint"]:
                return "checkpoint must name an actor file"
            reloader = Reloader(Path(values["checkpoint"]).expanduser())
            try:
                policy = reloader.load(current=self.policy)
            except CheckpointError as exc:
                return f"checkpoint not loaded, keeping {self.reloader.path}: {exc}"
        exploration = self.exploration
        noise = (values["exploration"], values["exploration_sigma"], values["ou_theta"])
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
        self.checkpoint = values["checkpoint"]
        self.max_age = values["max_observation_age"]
        self.stale_after = values["stale_after"]
        return None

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
        if reason != TERMINAL:
            self.get_logger().error(text, throttle_duration_sec=1.0)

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
        t1 = time.perf_counter()
        normalised = self.exploration(obs, msg.episode)
        action = self.policy.scaler.to_env(normalised)
        t2 = time.perf_counter()
        out = Action()
        out.header = msg.header  # echo stamp (the latency key) and frame_id
        out.episode = msg.episode
        out.step = msg.step
        out.action = action.astype(np.float32).tolist()
        out.policy_version = self.policy_version
        out.exploratory = self.exploration.exploratory
        self.inference.add(t2 - t1)
        self.compute.add(time.perf_counter() - t0)
        self.action_pub.publish(out)
        self.answered += 1

    # --- reloading -----------------------------------------------------------------
    def _reload(self) -> tuple[bool, str]:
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
        if self.reloader.changed():
            self._reload()

    def _on_reload(self, request, response):
        response.success, response.message = self._reload()
        return response

    # --- statistics ----------------------------------------------------------------
    def statistics(self) -> dict:
        return {
            "env_id": self.policy.meta.env_id, "checkpoint": str(self.reloader.path),
            "policy_version": self.policy_version, "answered": self.answered,
            "skipped": dict(self.skipped), "reloads": self.reloader.loads - 1,
            "stale_episodes": self.stale_episodes,
            "reload_failures": self.reloader.failures, "last_reload_error": self.reloader.last_error,
            "exploration": self.exploration_kind, "inference_backend": self.exploration.backend,
            "compute_us": self.compute.summary(1e6), "inference_us": self.inference.summary(1e6),
            "gc_collections": self.gc_control.collections, "gc_max_ms": self.gc_control.max_collect_s * 1e3,
        }

    def _check_stale(self) -> float | None:
        """Seconds since the last observation (None before the first); logs going stale and back."""
        if self.last_observation_at is None:
            return None
        silent = time.monotonic() - self.last_observation_at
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
        if self.stale:
            level, message = diagnostics.WARN, f"stale input: no observation for {silent:.1f} s"
        elif self.reloader.last_error:
            level, message = diagnostics.WARN, "last reload failed: " + self.reloader.last_error
        elif bad:
            level, message = diagnostics.WARN, f"{bad} observations not answered"
        status = diagnostics.status(f"{self.get_fully_qualified_name()}: policy", s["env_id"], values, level, message)
        self.diag_pub.publish(diagnostics.array(self, [status]))

    # --- running -------------------------------------------------------------------
    def run(self, stop) -> None:
        """Answer observations until `stop` (a StopSignal) is set."""
        executor = SingleThreadedExecutor(context=self.context)
        executor.add_node(self)
        # Subscribe last, right before spinning: with a depth-1 queue, observations that
        # arrive while the node is still starting up would be dropped unanswered.
        sub = self.create_subscription(Observation, names.OBSERVATION, self._on_observation,
                                       qos.CONTROL_SUBSCRIBER)
        if not self.lean_wait:
            while not stop:
                executor.spin_once(timeout_sec=self.housekeeping_period)
            return
        lean = LeanWait(self.context, [sub])
        self.gc_control.start()
        now = time.monotonic()
        next_housekeeping, next_watch, next_diag = now, now + self.watch_period, now + self.diag_period
        while not stop:
            # Wake at least every housekeeping period, so slack work runs while nothing comes.
            lean.wait(self.housekeeping_period)
            # Slack: an answer just went out (or nothing came); the next observation is
            # a period away. Each item below runs only when due.
            now = time.monotonic()
            if now >= next_housekeeping:
                executor.spin_once(timeout_sec=0.0)  # services, parameters
                next_housekeeping = now + self.housekeeping_period
            if self.watch and now >= next_watch:
                self._poll_checkpoint()
                next_watch = now + self.watch_period
            if now >= next_diag:
                self._publish_diagnostics()
                next_diag = now + self.diag_period
            self.gc_control.slack(now)

    def close(self) -> None:
        self.gc_control.stop()
        if self.stats_file:
            atomic_write_text(self.stats_file, json.dumps(self.statistics(), indent=2))


def main(args: list[str] | None = None) -> int:
    return run_node(PolicyNode, args)
