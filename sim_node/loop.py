"""sim_node's loop without ROS: episodes, the tick, the step it waits on, the schedule and statistics.

As ros2/demos pendulum_control keeps its motor and controller in plain classes and wires them
to ROS in pendulum_demo.cpp, `SimLoop` steps a gymnasium env and `sim_node/node.py` wires it to
topics, services and parameters. What the loop hands out goes through a `LoopOutput`: the node
turns each `ObservationRecord` into messages; a test keeps the records. What comes in reaches
it through narrow methods (`on_action`, `on_command`, `request_reset`), so the node only wires
ROS to them. Its clock is an argument (monotonic seconds), so a test can also drive the
schedule by hand.

A tick applies the valid answer to the current observation (or, with none, the fallback: hold
the last applied action | zero; drop_rate drops a valid answer the same way), steps the env
and publishes the next observation, flagged fallback_action where no answer applied, so
recordings stay true. A non-finite observation ends the episode.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

from ddpg_ros.envs import env_dt
from ddpg_ros.errors import ConfigError
from ddpg_ros.randomization import RandomizeError, randomized_env_of
from sim_node.action_gate import ActionGate
from sim_node.parameters import SimParameters
from sim_node.pending_step import Key, PendingStep
from sim_node.policy_watch import PolicyWatch
from sim_node.schedule import LockstepSchedule, RealtimeSchedule, loop_timing
from sim_node.sim_env import model_scale_of, perturbation_of
from sim_node.statistics import EpisodeDraws, LoopStatistics


@dataclass(slots=True)
class ObservationRecord:
    episode: int
    step: int
    stamp_ns: int
    observation: np.ndarray
    reward: float
    terminated: bool
    truncated: bool
    fallback_action: bool   # no answer applied in the step that led here


class LoopOutput(Protocol):
    """Where the loop's observations go (sim_node's publishers; a list in tests)."""

    def stamp_ns(self, sim_time_ns: int) -> int:
        """The stamp of the observation about to go out (its simulated time, or the wall clock)."""

    def compose(self, record: ObservationRecord):
        """`record` as it will be sent; composed before it counts as sent, so latency excludes it."""

    def publish(self, composed) -> None:
        """Send what `compose` returned."""

    def before_step(self) -> None:
        """The last moment to send anything that shows the physics as it is now."""


class SimLoop:
    def __init__(self, env, params: SimParameters, output: LoopOutput, log,
                 clock: Callable[[], float] = time.monotonic):
        """`env`: a PerturbedEnv (sim_env.make_sim_env); `log`: a logger
        (.warning, .error); `clock`: monotonic seconds."""
        self.env = env
        self.params = params
        self.output = output
        self.log = log
        self.clock = clock
        self.dt = env_dt(env)
        self.timing = loop_timing(params, self.dt)
        self.gate = ActionGate(env.action_space.low, env.action_space.high)
        self.stats = LoopStatistics(params.stats_window)
        self.pending = PendingStep(self.gate, self.stats, log)
        self.policy_watch = PolicyWatch(log)
        self.schedule = (LockstepSchedule(params, clock) if params.mode == "lockstep"
                         else RealtimeSchedule(self.timing.period, clock, self.stats))
        self.drop_rng = np.random.default_rng(params.seed)
        self.randomized = randomized_env_of(env)  # the randomize draws and the whole-model scales
        self.draws = EpisodeDraws(self.randomized)
        self.episode = -1
        self.step_in_episode = 0
        self.total_steps = 0
        self.sim_time_ns = 0
        self.episode_return = 0.0
        self.last_action = self.gate.zero()
        self._reset_requested = False   # ~/reset: the next tick starts a new episode

    def set_params(self, new: SimParameters) -> str | None:
        """A live change the parameter checks passed: applied from the next tick, or the reason it is not."""
        try:
            timing = loop_timing(new, self.dt)
            perturbation = perturbation_of(new, self.dt)
            self._set_scale(new)  # the one change that can still fail: before the others apply
        except (ConfigError, RandomizeError) as exc:
            return str(exc)
        if perturbation != self.env.p:
            self.env.set(perturbation)
        self.params = new
        self.timing = timing
        self.schedule.retime(timing.period, new)
        return None

    def _set_scale(self, new: SimParameters) -> None:
        scale = model_scale_of(new)
        if self.randomized is None:
            if scale.physics:
                raise ConfigError("this env has no RandomizedEnv to scale (sim_env.make_sim_env makes one)")
        elif scale != self.randomized.scale:
            self.randomized.set_scale(scale)

    # --- what comes in ------------------------------------------------------------------
    def on_action(self, answered: Key, values, received: float) -> None:
        """An Action answering observation `answered` (episode, step, stamp_ns), with `values`,
        taken at monotonic `received`: the gate checks it against the step the loop waits on."""
        self.pending.on_action(answered, values, received)

    def on_command(self, values, received: float) -> None:
        """A ros2_control command (no stamp: the newest answers the current observation)."""
        self.pending.on_command(values, received)

    def request_reset(self) -> int:
        """~/reset: the next tick starts a new episode, whose number this returns."""
        self._reset_requested = True
        return self.episode + 1

    # --- episodes and ticks ---------------------------------------------------------
    def start(self) -> None:
        """The first episode's observation, and the schedule's first tick from now."""
        self.reset()
        self.schedule.start(self.clock())

    def reset(self) -> None:
        if self.episode >= 0 and not self.pending.episode_over:  # a reset asked for mid-episode ends it
            self.stats.episode_returns.append(self.episode_return)
        self.episode += 1
        self.step_in_episode = 0
        self.episode_return = 0.0
        self._reset_requested = False
        seeded = self.params.seed_every_episode or self.episode == 0
        obs, _ = self.env.reset(seed=self.params.seed + self.episode if seeded else None)
        self.draws.add(self.episode)
        self._publish(obs, 0.0, False, False, False)

    def tick(self) -> None:
        """Apply the answer (or the fallback), step, publish; or start the next episode."""
        self.stats.ticks += 1
        self.output.before_step()
        if self._reset_requested or self.pending.episode_over:
            self.reset()
            return
        action = self.pending.answer
        params = self.params
        if action is not None and params.drop_rate > 0 and self.drop_rng.random() < params.drop_rate:
            action = None
            self.stats.dropped += 1
        elif action is None:
            self.stats.misses += 1
            self.policy_watch.missed(self.clock(), self.episode, self.step_in_episode, params.fallback)
        else:
            self.policy_watch.answered(self.clock())
        fallback_action = action is None
        if fallback_action:
            action = self.last_action if params.fallback == "hold" else self.gate.zero()
        # The gate only lets finite actions through and the fallbacks are finite by
        # construction; this is the last line that guarantees the physics never sees NaN.
        assert np.all(np.isfinite(action)), action
        started = self.clock()
        obs, reward, terminated, truncated, _ = self.env.step(action)
        self.stats.physics.add(self.clock() - started)
        self.last_action = action
        self.total_steps += 1
        self.step_in_episode += 1
        self.sim_time_ns += self.timing.sim_dt_ns
        self.episode_return += float(reward)
        if not np.all(np.isfinite(obs)):
            # Unstable physics: end the episode rather than publish NaN to the policy.
            self.stats.non_finite_observations += 1
            self.log.error(f"{params.env_id} produced a non-finite observation; resetting")
            obs = np.nan_to_num(obs, nan=0.0, posinf=0.0, neginf=0.0)
            truncated = True
        if terminated or truncated:
            self.stats.episode_returns.append(self.episode_return)
        self._publish(obs, reward, terminated, truncated, fallback_action)

    def _publish(self, obs, reward, terminated: bool, truncated: bool, fallback_action: bool) -> None:
        started = self.clock()
        stamp_ns = self.output.stamp_ns(self.sim_time_ns)
        record = ObservationRecord(self.episode, self.step_in_episode, stamp_ns, obs, float(reward),
                                   bool(terminated), bool(truncated), fallback_action)
        composed = self.output.compose(record)
        self.pending.expect((self.episode, self.step_in_episode, stamp_ns), bool(terminated or truncated),
                            self.clock())
        self.output.publish(composed)
        self.stats.publish.add(self.clock() - started)

    # --- the schedule ----------------------------------------------------------------
    def settled(self) -> bool:
        """Nothing more to wait for before the next tick: answered, terminal, or a reset asked for."""
        pending = self.pending
        return pending.answer is not None or pending.episode_over or self._reset_requested

    def advance(self, now: float) -> tuple[float, bool] | None:
        """Tick if one is due at `now` (None: look at the new state at once), else (when to wake,
        whether this is slack time)."""
        settled = self.settled()
        if self.schedule.due(now, settled):
            self.tick()
            self.schedule.ticked(now)
            return None
        return self.schedule.wake(now, settled, self.pending.published_at)

    def done(self) -> bool:
        params = self.params
        return ((params.max_steps > 0 and self.total_steps >= params.max_steps)
                or (params.max_episodes > 0 and len(self.stats.episode_returns) >= params.max_episodes))

    # --- what goes out: the log, /diagnostics and the files ---------------------------
    def describe(self) -> str:
        """The loop's settings, for the node's first log line."""
        params, space = self.params, self.env.observation_space
        return (f"{params.env_id}: mode={params.mode} rate={self.timing.rate_hz:.1f} Hz fallback={params.fallback} "
                f"obs_dim={space.shape[0]} act_dim={self.gate.act_dim}")

    def current_step(self) -> tuple[int, int]:
        """(episode, step) of the observation out last."""
        return self.episode, self.step_in_episode

    def latencies(self) -> np.ndarray:
        """The latencies kept (the last stats_window), in seconds: the latency file's contents."""
        return self.stats.latency.values()

    def statistics(self) -> dict:
        """The counts and summaries: the stats file's contents, and what /diagnostics shows."""
        first, last = self.schedule.first_tick, self.schedule.last_tick
        elapsed = (last - first) if last and first else 0.0
        return {
            "env_id": self.params.env_id, "mode": self.params.mode, "rate_hz": self.timing.rate_hz,
            "steps": self.total_steps, "ticks": self.stats.ticks, "episodes": self.episode + 1,
            "achieved_rate_hz": (self.stats.ticks / elapsed) if elapsed > 0 else 0.0,
            **self.stats.counts(), **self.draws.summary(),
        }

    def close(self) -> None:
        self.env.close()
