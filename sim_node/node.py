"""The simulator node: steps a gymnasium environment and publishes what it sees.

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
the observation says so) are parameters, live like the rate.

Latency is measured here, on this process's monotonic clock: from publishing observation
t to receiving the action that echoes its stamp.
"""

from __future__ import annotations

import array
import io
import json
import math
import time
from collections import Counter

import numpy as np
from ddpg_ros_msgs.msg import Action, Observation
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from ddpg_ros.atomic import atomic_write_bytes, atomic_write_text
from ddpg_ros.envs import make_env
from ddpg_ros.errors import ConfigError
from ddpg_ros.joints import MujocoJoints
from ddpg_ros.perturbation import Perturbation, PerturbedEnv
from ddpg_ros.ros import diagnostics, discovery, loop_qos, names
from ddpg_ros.ros.lean import GcControl, LeanWait
from ddpg_ros.ros.node_main import run_node
from ddpg_ros.ros.parameters import NodeParameters
from ddpg_ros.ros.reason_log import ReasonLog
from ddpg_ros.ros.stamps import stamp_ns, time_msg
from ddpg_ros.ros.stats import Samples
from sim_node import action_gate, peers
from sim_node.action_gate import ActionGate
from sim_node.parameters import PARAMETERS, SimParameters

# Time step of envs without env.dt (MountainCarContinuous) when no rate_hz is given.
DEFAULT_DT = 0.02


def _names(nodes: set[str]) -> str:
    return ", ".join(sorted(nodes)) or "-"


class SimNode(Node):
    PARAMETERS = PARAMETERS

    def __init__(self):
        super().__init__("sim_node")
        params = NodeParameters(self, SimParameters, apply=self._apply_live).current
        self._take_parameters(params)
        env = make_env(self.env_id, seed=self.seed, max_episode_steps=self.max_episode_steps or None)
        self.dt = float(getattr(env.unwrapped, "dt", 0.0) or 0.0)
        self.env = PerturbedEnv(env, self._perturbation(params), self._noise_scale(params, env), self.seed)
        self.last_tick = None
        self._set_rate(self._rate_for(params.rate_hz))
        space = self.env.action_space
        self.gate = ActionGate(space.low, space.high)
        self.ros2_control = params.interface == "ros2_control"
        self.joints = MujocoJoints.of_env(self.env) if self.publish_joint_states or self.ros2_control else None
        if self.ros2_control and self.joints is None:
            raise ConfigError(f"{self.env_id} is not a MuJoCo env: interface ros2_control needs joints to publish")

        self._create_endpoints()
        self._init_loop_state()
        self._init_statistics()
        self.get_logger().info(
            f"{self.env_id}: mode={self.mode} rate={self.rate_hz:.1f} Hz fallback={self.fallback} "
            f"obs_dim={self.env.observation_space.shape[0]} act_dim={self.gate.act_dim}"
            + (f" joints={len(self.joints.names)}" if self.joints else "") + f"; {discovery.describe()}")

    def _take_parameters(self, params: SimParameters) -> None:
        """The start-up values, as attributes the hot path reads directly."""
        for name in ("env_id", "seed", "seed_every_episode", "mode", "action_timeout", "fallback",
                     "max_episode_steps", "drop_rate", "publish_joint_states", "publish_clock", "max_steps",
                     "max_episodes", "wait_for_policy", "wait_for_recorder", "min_subscribers", "diagnostics_period",
                     "stats_file", "latency_file", "stats_window", "lean_wait", "housekeeping_period"):
            setattr(self, name, getattr(params, name))
        self.gc_control = GcControl(params.gc_in_slack)
        self.drop_rng = np.random.default_rng(self.seed)

    def _perturbation(self, values) -> Perturbation:
        """The obs_noise and inject_delay_ms of `values` (drops are the node's, not the env's)."""
        if values.inject_delay_ms > 0 and not self.dt:
            raise ConfigError(f"{self.env_id} has no env.dt, so inject_delay_ms has no step to delay within")
        return Perturbation(obs_noise=values.obs_noise, action_delay_ms=values.inject_delay_ms)

    def _noise_scale(self, params: SimParameters, env) -> np.ndarray:
        scale, obs_dim = np.asarray(params.obs_noise_scale, dtype=np.float64), env.observation_space.shape[0]
        if scale.shape not in ((1,), (obs_dim,)):
            raise ConfigError(f"obs_noise_scale must have 1 or {obs_dim} values ({self.env_id}'s observation), "
                              f"got {len(scale)}")
        return np.broadcast_to(scale, (obs_dim,)).copy()

    def _rate_for(self, rate_hz: float) -> float:
        """The loop rate for a rate_hz value: itself, else 1/env.dt (ConfigError where the env has none
        and the mode needs one; lockstep only names a time step with it)."""
        if rate_hz > 0:
            return float(rate_hz)
        if self.dt > 0:
            return 1.0 / self.dt
        if self.mode == "realtime":
            raise ConfigError(f"{self.env_id} has no env.dt to take the rate from; set rate_hz")
        return 1.0 / DEFAULT_DT

    def _set_rate(self, rate_hz: float) -> None:
        self.rate_hz = rate_hz
        self.period = 1.0 / rate_hz
        # Simulated time advances by env.dt per step (or by the period where the env has none).
        self.sim_dt_ns = int(round((self.dt or self.period) * 1e9))
        if self.last_tick is not None and self.mode == "realtime":
            self.next_tick = self.last_tick + self.period  # the next tick keeps to the new period

    def _apply_live(self, values: SimParameters) -> str | None:
        """A `ros2 param set` the checks passed: applied from the next tick, or the reason it is not."""
        try:
            rate_hz = self._rate_for(values.rate_hz)
            perturbation = self._perturbation(values)
        except ConfigError as exc:
            return str(exc)
        if perturbation != self.env.p:
            self.env.set(perturbation)
        self.drop_rate = values.drop_rate
        self.fallback = values.fallback
        self.action_timeout = values.action_timeout
        self.diagnostics_period = values.diagnostics_period
        if rate_hz != self.rate_hz:
            self._set_rate(rate_hz)
        return None

    def _create_endpoints(self) -> None:
        self.obs_pub = self.create_publisher(Observation, names.OBSERVATION, loop_qos.STREAM_PUBLISHER)
        self.joint_pub = (self.create_publisher(JointState, names.JOINT_STATES, loop_qos.STREAM_PUBLISHER)
                          if self.joints else None)
        self.clock_pub = self.create_publisher(Clock, names.CLOCK, 10) if self.publish_clock else None
        self.diag_pub = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, loop_qos.DIAGNOSTICS_QOS)
        if self.ros2_control:  # joint_states out (at each step), forward_command_controller's commands in
            self.action_sub = self.create_subscription(Float64MultiArray, names.COMMANDS, self._on_command,
                                                       loop_qos.ACTION_GATE_SUBSCRIBER)
        else:
            self.action_sub = self.create_subscription(Action, names.ACTION, self._on_action,
                                                       loop_qos.ACTION_GATE_SUBSCRIBER)
        self.state_pub = self.joint_pub if self.ros2_control else self.obs_pub  # what the policy acts on
        self.create_service(Trigger, names.RESET, self._on_reset)
        self.executor_ = SingleThreadedExecutor(context=self.context)
        self.executor_.add_node(self)
        self.lean = LeanWait(self.context, [self.action_sub])
        self.recorder_reports = peers.RecorderReports(self) if self.wait_for_policy and self.wait_for_recorder else None

    def _init_loop_state(self) -> None:
        self.episode = -1
        self.step_in_episode = 0
        self.total_steps = 0
        self.sim_time_ns = 0
        self.current: tuple[int, int, int] | None = None   # (episode, step, stamp_ns) published last
        self.previous: tuple[int, int, int] | None = None
        self.published_at = 0.0      # monotonic time the current observation went out
        self.previous_published_at = 0.0
        self.episode_over = False     # the current observation is terminal or truncated
        self.answer: np.ndarray | None = None
        self.last_action = self.gate.zero()
        self.reset_requested = False
        self.episode_return = 0.0
        self.joint_states_stamp = None  # stamp of the joint_states due in slack time (None: none due)

    def _init_statistics(self) -> None:
        self.latency = Samples(self.stats_window)
        self.tick_lateness = Samples(self.stats_window)
        self.first_tick = None
        self.ticks = 0
        self.misses = 0
        self.dropped = 0  # drop_rate's: valid answers not applied
        self.overruns = 0
        self.rejected = Counter()
        self.reject_log = ReasonLog()
        self.non_finite_observations = 0
        self.episode_returns: list[float] = []

    # --- callbacks -----------------------------------------------------------------
    def _on_action(self, msg: Action) -> None:
        received = time.monotonic()
        if self.current is None:
            return
        answered = (msg.episode, msg.step, stamp_ns(msg.header.stamp))
        reason = self.gate.classify_target(answered, self.current, self.previous)
        if reason == action_gate.LATE:
            self.latency.add(received - self.previous_published_at)
        if reason is None:
            if self.answer is not None:
                reason = action_gate.DUPLICATE
            elif self.episode_over:
                # Nothing to step: the next tick resets. Not an error, but counted.
                reason = action_gate.TERMINAL
        if reason is None:
            action, reason = self.gate.accept(msg.action)
            if action is not None:
                self.latency.add(received - self.published_at)
                self.answer = action
        if reason is not None:
            self._reject(reason, received, lambda: f"action for episode {msg.episode} step {msg.step} "
                                                   f"({len(msg.action)} values)")

    def _on_command(self, msg: Float64MultiArray) -> None:
        """ros2_control: the newest command is applied at the next tick, as hardware takes it; it has
        no stamp, so the latency is from the joint_states last published to its first command."""
        received = time.monotonic()
        if self.current is None:
            return
        if self.episode_over:
            self._reject(action_gate.TERMINAL, received, str)
            return
        action, reason = self.gate.accept(msg.data)
        if action is not None:
            if self.answer is None:
                self.latency.add(received - self.published_at)
            self.answer = action
        if reason is not None:
            self._reject(reason, received, lambda: f"command ({len(msg.data)} values)")

    def _reject(self, reason: str, received: float, describe) -> None:
        """Count a rejected (or clamped) answer; log one line a second per reason (ReasonLog)."""
        self.rejected[reason] += 1
        if reason == action_gate.TERMINAL:
            return
        more = self.reject_log.due(reason, received)
        if more is not None:
            self.get_logger().warning(f"{describe()}: {reason} (current: episode {self.current[0]} step "
                                      f"{self.current[1]}){ReasonLog.since(more)}")

    def _on_reset(self, request, response):
        self.reset_requested = True
        response.success = True
        response.message = f"episode {self.episode + 1} starts at the next step"
        return response

    # --- the loop ------------------------------------------------------------------
    def _publish(self, obs: np.ndarray, reward: float, terminated: bool, truncated: bool,
                 fallback_action: bool = False) -> None:
        if self.publish_clock:
            stamp_ns = self.sim_time_ns
            self.clock_pub.publish(Clock(clock=time_msg(stamp_ns)))
        else:
            stamp_ns = self.get_clock().now().nanoseconds
        stamp = time_msg(stamp_ns)
        msg = Observation()
        msg.header.stamp = stamp
        msg.header.frame_id = self.env_id
        msg.episode = self.episode
        msg.step = self.step_in_episode
        msg.observation = array.array("f", np.asarray(obs, dtype=np.float32).tobytes())
        msg.reward = float(reward)
        msg.terminated = bool(terminated)
        msg.truncated = bool(truncated)
        msg.fallback_action = fallback_action
        self.previous, self.previous_published_at = self.current, self.published_at
        self.current = (self.episode, self.step_in_episode, stamp_ns)
        self.answer = None
        self.episode_over = bool(terminated or truncated)
        self.published_at = time.monotonic()
        if self.ros2_control and not self.episode_over:
            # The policy acts on joint_states: at once. A terminal state is not published there: a
            # command has no stamp to say what it answers, and an answer to the terminal state
            # would be applied to the reset one (Observation still carries the terminal state).
            self._publish_joints(stamp)
        self.obs_pub.publish(msg)
        # Otherwise joint_states (for tools, not for the policy) waits for slack time: the physics
        # does not move before the next tick, which publishes it first if slack never came.
        self.joint_states_stamp = stamp if self.joint_pub is not None and not self.ros2_control else None

    def _publish_joints(self, stamp) -> None:
        js = JointState(name=self.joints.names, position=self.joints.positions(),
                        velocity=self.joints.velocities())
        js.header.stamp = stamp
        self.joint_states_stamp = None
        self.joint_pub.publish(js)

    def _reset_env(self) -> None:
        if self.episode >= 0 and not self.episode_over:  # a reset asked for mid-episode ends it
            self.episode_returns.append(self.episode_return)
        self.episode += 1
        self.step_in_episode = 0
        self.episode_return = 0.0
        self.reset_requested = False
        seeded = self.seed_every_episode or self.episode == 0
        obs, _ = self.env.reset(seed=self.seed + self.episode if seeded else None)
        self._publish(obs, 0.0, False, False)

    def _tick(self) -> None:
        """Apply the answer (or the fallback), step, publish."""
        self.ticks += 1
        if self.joint_states_stamp is not None:
            self._publish_joints(self.joint_states_stamp)
        if self.reset_requested or self.episode_over:
            self._reset_env()
            return
        action = self.answer
        if action is not None and self.drop_rate > 0 and self.drop_rng.random() < self.drop_rate:
            action, self.dropped = None, self.dropped + 1
        elif action is None:
            self.misses += 1
        fallback_action = action is None
        if fallback_action:
            action = self.last_action if self.fallback == "hold" else self.gate.zero()
        # The gate only lets finite actions through and the fallbacks are finite by
        # construction; this is the last line that guarantees the physics never sees NaN.
        assert np.all(np.isfinite(action)), action
        obs, reward, terminated, truncated, _ = self.env.step(action)
        self.last_action = action
        self.total_steps += 1
        self.step_in_episode += 1
        self.sim_time_ns += self.sim_dt_ns
        self.episode_return += float(reward)
        if not np.all(np.isfinite(obs)):
            # Unstable physics: end the episode rather than publish NaN to the policy.
            self.non_finite_observations += 1
            self.get_logger().error(f"{self.env_id} produced a non-finite observation; resetting")
            obs = np.nan_to_num(obs, nan=0.0, posinf=0.0, neginf=0.0)
            truncated = True
        if terminated or truncated:
            self.episode_returns.append(self.episode_return)
        self._publish(obs, reward, terminated, truncated, fallback_action)

    def _ready(self) -> tuple[bool, str]:
        """Whether the loop may start, and what it waits for (or found)."""
        subscribers = self.state_pub.get_subscription_count()
        answerers = self.action_sub.get_publisher_count()
        state, answer = self.state_pub.topic_name, self.action_sub.topic_name
        answering, recording = peers.policies_and_recorders(self, state, answer)
        wanted = f"a policy: a node that subscribes to '{state}' and publishes '{answer}'"
        recorders_ready = set()
        if self.wait_for_recorder:
            wanted += "; and a recorder: another node that subscribes to both, matched to both publishers"
            recorders_ready = self.recorder_reports.ready(recording)
        found = (f"{subscribers} {state} subscribers, {answerers} {answer} publishers; "
                 f"policy {_names(answering)}, recorder {_names(recording)} (ready: {_names(recorders_ready)})")
        # Matched endpoints (not just graph entries): the counts are of our own matched peers.
        needed = max(self.min_subscribers, 2 if self.wait_for_recorder else 1)
        ready = (subscribers >= needed and answerers > 0 and bool(answering)
                 and (bool(recorders_ready) or not self.wait_for_recorder))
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

    def _done(self) -> bool:
        return ((self.max_steps > 0 and self.total_steps >= self.max_steps)
                or (self.max_episodes > 0 and len(self.episode_returns) >= self.max_episodes))

    def _wait(self, timeout: float) -> None:
        """Wait for an action (or anything else, without the lean wait) up to `timeout` s."""
        if self.lean_wait:
            self.lean.wait(timeout)
        else:
            self.executor_.spin_once(timeout_sec=timeout)

    def _slack(self, now: float) -> bool:
        """What can wait for slack time: services and parameters, diagnostics, garbage
        collection. True when something ran (the loop then looks at its state again)."""
        ran = False
        if self.joint_states_stamp is not None:
            self._publish_joints(self.joint_states_stamp)
            ran = True
        if self.lean_wait and now >= self.next_housekeeping:
            self.executor_.spin_once(timeout_sec=0.0)
            self.next_housekeeping = now + self.housekeeping_period
            ran = True
        if now >= self.next_diag:
            self._publish_diagnostics()
            self.next_diag = now + self.diagnostics_period
            ran = True
        collections = self.gc_control.collections
        self.gc_control.slack(now)
        return ran or self.gc_control.collections != collections

    def run(self, stop) -> None:
        """Step the env until max_steps or until `stop` (a StopSignal) is set."""
        if self.wait_for_policy:
            self._wait_for_policy(stop)
            if stop:  # stopped while waiting: nothing was published, nothing to step
                return
        self.gc_control.start()
        now = time.monotonic()
        self.next_diag = now + self.diagnostics_period
        self.next_housekeeping = now + self.housekeeping_period
        self._reset_env()
        now = time.monotonic()
        self.first_tick = now
        self.next_tick = now + self.period        # realtime
        self.deadline = now + self.action_timeout  # lockstep
        step = self._lockstep if self.mode == "lockstep" else self._realtime
        while not stop and not self._done():
            now = time.monotonic()
            waiting = step(now)
            if waiting is None:  # it ticked: look at the new state at once
                continue
            wake, slack = waiting
            if slack and self._slack(now):
                continue
            self._wait(max(0.0, wake - now))
        if self.joint_states_stamp is not None:
            self._publish_joints(self.joint_states_stamp)
        self._publish_diagnostics()

    def _lockstep(self, now: float) -> tuple[float, bool] | None:
        """Tick on the answer or at the deadline (None), else (when to wake, whether this is slack time)."""
        if self.answer is not None or self.episode_over or self.reset_requested or now >= self.deadline:
            self._tick()
            self.last_tick = time.monotonic()
            self.deadline = self.last_tick + self.action_timeout
            return None
        return self.deadline, True  # the policy is computing; nothing of ours is on its path

    def _realtime(self, now: float) -> tuple[float, bool] | None:
        """Tick when due (None), else (when to wake, whether this is slack time)."""
        if now >= self.next_tick:
            self.tick_lateness.add(now - self.next_tick)
            self._tick()
            self.last_tick = self.next_tick
            self.next_tick += self.period
            if time.monotonic() > self.next_tick:
                # This tick ran past the next one: skip ahead rather than burst.
                self.overruns += 1
                behind = math.ceil((time.monotonic() - self.next_tick) / self.period)
                self.next_tick += behind * self.period
            return None
        # Slack: the current step is answered (or will not be before the tick), or half a
        # period has gone by without an answer. Until then only an answer wakes the loop,
        # or the half-period mark: without it, a sim whose policy is gone (or was never
        # there) would sleep from tick to tick and never publish diagnostics or serve services.
        settled = self.answer is not None or self.episode_over or self.reset_requested
        half_period_mark = self.published_at + 0.5 * self.period
        if not settled and now < half_period_mark:
            return min(self.next_tick, half_period_mark), False
        return self.next_tick, self.next_tick - now > 0.1 * self.period

    # --- statistics ----------------------------------------------------------------
    def statistics(self) -> dict:
        elapsed = (self.last_tick - self.first_tick) if self.last_tick and self.first_tick else 0.0
        return {
            "env_id": self.env_id, "mode": self.mode, "rate_hz": self.rate_hz,
            "steps": self.total_steps, "ticks": self.ticks, "episodes": self.episode + 1,
            "achieved_rate_hz": (self.ticks / elapsed) if elapsed > 0 else 0.0,
            "deadline_misses": self.misses, "dropped": self.dropped, "overruns": self.overruns,
            "rejected": dict(self.rejected), "non_finite_observations": self.non_finite_observations,
            "latency_ms": self.latency.summary(1e3), "tick_lateness_ms": self.tick_lateness.summary(1e3),
            "episode_returns": self.episode_returns[-100:],
            "gc_collections": self.gc_control.collections, "gc_max_ms": self.gc_control.max_collect_s * 1e3,
        }

    def _publish_diagnostics(self) -> None:
        s = self.statistics()
        values = {k: v for k, v in s.items() if not isinstance(v, (dict, list))}
        values.update(diagnostics.flatten("latency_ms", s["latency_ms"]))
        values.update(diagnostics.flatten("tick_lateness_ms", s["tick_lateness_ms"]))
        values.update(diagnostics.flatten("rejected", s["rejected"]))
        values["episode"] = self.episode
        values["step"] = self.step_in_episode
        level = diagnostics.OK
        message = "ok"
        if self.ticks and self.misses > 0.05 * self.ticks:
            level, message = diagnostics.WARN, f"{self.misses} deadline misses in {self.ticks} ticks"
        status = diagnostics.status(f"{self.get_fully_qualified_name()}: loop", self.env_id,
                                    values, level, message)
        self.diag_pub.publish(diagnostics.array(self, [status]))

    def close(self) -> None:
        self.gc_control.stop()
        if self.latency_file:
            buffer = io.BytesIO()
            np.save(buffer, self.latency.values())
            atomic_write_bytes(self.latency_file, buffer.getvalue())
        if self.stats_file:
            atomic_write_text(self.stats_file, json.dumps(self.statistics(), indent=2))
        s = self.statistics()
        self.get_logger().info(
            f"stopped after {s['steps']} steps, {s['episodes']} episodes: rate {s['achieved_rate_hz']:.2f} Hz, "
            f"misses {s['deadline_misses']}" + (f", dropped {s['dropped']}" if s["dropped"] else "")
            + f", rejected {s['rejected']}, latency ms {s['latency_ms']}")
        self.env.close()


def main(args: list[str] | None = None) -> int:
    return run_node(SimNode, args)
