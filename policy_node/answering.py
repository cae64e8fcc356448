"""policy_node's answering, apart from its ROS wiring (no rclpy; tests drive it in-process).

`Answering` holds the actor in use and its version, checks each observation (terminal, too
old, wrong size, non-finite: not answered, counted by reason, logged once a second per
reason), answers it with the exploration's action (an actor that takes its last action gets
the one sent last in its episode, zero at its start, as envs.LastActionInObservation composes
it in training), and keeps what /diagnostics and the stats file show: the counts, the compute
and inference times, and whether the input went stale. A reload or a live change of
checkpoint or exploration builds the new actor whole before it replaces the running one,
which stays when anything fails; so does an actor that comes on actor_topic
(policy_node.actor_messages). With actor_topic and no checkpoint the node subscribes to its
inputs only once the first valid actor has come (so a lockstep sim waits for it); an input
that reaches Answering before then is not answered (counted as no_actor). The node (policy_node.node) and
the standard topics (policy_node.standard_topics) wire it to ROS.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ddpg_ros.ddpg.checkpoint import CheckpointError
from ddpg_ros.ddpg.policy import Policy
from ddpg_ros.ddpg.action_scaler import ActionScaler
from ddpg_ros.envs import same_env
from ddpg_ros.errors import ConfigError
from ddpg_ros.interface.file import Interface
from ddpg_ros.ros.reason_log import ReasonLog
from ddpg_ros.ros.stamps import stamp_ns
from ddpg_ros.interface.messages import NON_FINITE, TERMINAL, TOO_OLD, WRONG_SIZE
from ddpg_ros.ros.stats import Samples
from policy_node.actor_messages import ActorMessages
from policy_node.exploration import Exploration
from policy_node.parameters import PolicyParameters
from policy_node.reloader import Reloader

NO_ACTOR = "no_actor"  # actor_topic set and no actor came yet: not answered, counted, not a fault


@dataclass(frozen=True)
class Actor:
    """The actor that answers: the checkpoint file's reloader (None without a checkpoint), its
    Policy, the exploration around it (seeded `seed + version`), its version and where it came
    from in words (the file, or actor_topic and the message's version)."""

    reloader: Reloader | None
    policy: Policy
    exploration: Exploration
    version: int
    source: str

    @property
    def takes_last_action(self) -> bool:
        return self.policy.meta.input_dim > self.policy.meta.obs_dim


def _noise(params: PolicyParameters) -> tuple[str, float, float]:
    return params.exploration, params.exploration_sigma, params.ou_theta


class Answering:
    """`logger` has info/warning/error (the node's, or a logging.Logger); `clock_ns()` is the
    time the observations' stamps are compared with (the node's clock), read only when
    `max_observation_age` is set."""

    def __init__(self, params: PolicyParameters, logger, clock_ns: Callable[[], int]):
        self.params, self.logger, self.clock_ns = params, logger, clock_ns
        self.actor: Actor | None = None  # while configured (and, with actor_topic, once one came)
        self.delivered = ActorMessages(params.actor_topic, logger.warning)
        self.policy_version = 0  # of the last actor used; a new one is the next
        self.last_sent, self.last_sent_episode = None, None  # the last action, for actors that take it
        self.warned_env: set[str] = set()
        self.answered = 0
        self.skipped = Counter()
        self.skip_log = ReasonLog()
        self.compute = Samples(20_000)    # input to action out, seconds (measured by the caller)
        self.inference = Samples(20_000)  # the actor (and noise) alone, seconds
        self.last_input_at: float | None = None  # monotonic: an Observation, or any standard topic
        self.stale = False
        self.stale_episodes = 0  # times the input went stale

    # --- the actor in use ----------------------------------------------------------
    def load(self) -> Actor | None:
        """The parameters' checkpoint with its exploration, as the next version, not yet in use;
        None without a checkpoint when actors come on actor_topic (ConfigError, CheckpointError)."""
        if not self.params.checkpoint:
            if self.params.actor_topic:
                return None
            raise ConfigError("parameter 'checkpoint' is required (-p checkpoint:=/path/actor.safetensors), "
                              "unless actors come on a topic (-p actor_topic:=TOPIC)")
        reloader = Reloader(Path(self.params.checkpoint).expanduser(), self.logger.warning)
        policy = reloader.load()
        try:
            return self._actor(reloader, policy, self.policy_version + 1, self.params)
        except ValueError as exc:
            raise ConfigError(str(exc)) from exc

    def use(self, actor: Actor | None) -> None:
        """Answer with `actor` from the next observation on (None: unconfigured)."""
        self.actor = actor
        if actor is not None:
            self.policy_version = actor.version

    def _actor(self, reloader: Reloader | None, policy: Policy, version: int, params: PolicyParameters,
               source: str | None = None) -> Actor:
        """`policy` (from `source`, else the reloader's file) with a new exploration of `params`
        (ValueError for a bad noise)."""
        kind, sigma, ou_theta = _noise(params)
        exploration = Exploration(kind, sigma, policy, seed=params.seed + version, ou_theta=ou_theta)
        return Actor(reloader, policy, exploration, version, source or str(reloader.path))

    def reload(self) -> tuple[bool, str]:
        """The actor's file loaded again (a change noticed, or ~/reload): whether it is in use, in words."""
        actor = self.actor
        if actor is None or actor.reloader is None:
            return False, ("no checkpoint file: actors come on " + self.delivered.topic if self.delivered.topic
                           else "not configured: the checkpoint is loaded at configure")
        try:
            policy = actor.reloader.load(current=actor.policy)
        except CheckpointError as exc:
            text = f"reload failed, keeping policy version {actor.version}: {exc}"
            self.logger.error(text)
            return False, text
        self.use(self._actor(actor.reloader, policy, actor.version + 1, self.params))
        text = (f"policy version {self.policy_version} from {actor.reloader.path} "
                f"(trained {policy.meta.step} steps, loaded in {actor.reloader.last_load_ms:.1f} ms)")
        self.logger.info(text)
        return True, text

    def poll_checkpoint(self) -> None:
        if self.actor is not None and self.actor.reloader is not None and self.actor.reloader.changed():
            self.reload()

    def take(self, msg, interface: Interface | None = None) -> bool:
        """An actor that came on actor_topic (a ddpg_ros_msgs/Policy), in use from the next answer
        once checked, with the message's version; refused in one logged line, the running actor
        kept, otherwise. Whether it is in use."""
        actor, delivered = self.actor, self.delivered
        try:
            policy = delivered.check(msg, actor.policy if actor else None, interface)
            new = self._actor(actor.reloader if actor else None, policy, msg.version, self.params,
                              delivered.source(msg))
        except (CheckpointError, ValueError) as exc:
            keeping = f"keeping policy version {actor.version}" if actor else "still no actor: answering nothing"
            self.logger.error(f"actor refused, {keeping}: {delivered.refuse(exc)}")
            return False
        delivered.took(policy)
        self.use(new)
        self.logger.info(f"policy version {new.version} from {delivered.topic} (env {policy.meta.env_id}, "
                         f"trained {policy.meta.step} steps, checked and loaded in {delivered.last_load_ms:.1f} ms)")
        return True

    def change(self, params: PolicyParameters) -> str | None:
        """A live parameter change that passed its checks: the reason it is refused, or None once
        it is in use. Unconfigured, the values are kept for the next `load`."""
        actor = self.actor
        if actor is not None:
            new = self._changed_actor(actor, params)
            if isinstance(new, str):
                return new
            if new.policy is not actor.policy:
                self.logger.info(f"policy version {new.version} from {new.source}")
            self.use(new)
        self.params = params
        return None

    def _changed_actor(self, actor: Actor, params: PolicyParameters) -> Actor | str:
        """The actor for `params`: a new checkpoint loaded and a new exploration built before
        anything changes, or the reason either failed."""
        reloader, policy = actor.reloader, actor.policy
        if params.checkpoint != self.params.checkpoint:
            if not params.checkpoint:
                return "checkpoint must name an actor file"
            reloader = Reloader(Path(params.checkpoint).expanduser(), self.logger.warning)
            try:
                policy = reloader.load(current=actor.policy)
            except CheckpointError as exc:
                return f"checkpoint not loaded, keeping {actor.source}: {exc}"
        if policy is actor.policy and _noise(params) == _noise(self.params):
            return actor
        try:
            return self._actor(reloader, policy, actor.version + (policy is not actor.policy), params,
                               actor.source if policy is actor.policy else None)
        except ValueError as exc:
            return str(exc)

    # --- the hot path --------------------------------------------------------------
    def answer(self, msg) -> np.ndarray | None:
        """The action for an Observation message in the checkpoint's bounds, or None when it is
        not to be answered (counted by reason)."""
        obs = self._checked(msg)
        return None if obs is None else self.act(obs, None, msg.episode)

    def _checked(self, msg) -> np.ndarray | None:
        self.last_input_at = time.monotonic()
        if self.waiting():
            return None
        if msg.terminated or msg.truncated:
            self.skipped[TERMINAL] += 1
            return None
        max_age = self.params.max_observation_age
        if max_age > 0:
            age = (self.clock_ns() - stamp_ns(msg.header.stamp)) * 1e-9
            if age > max_age:
                hint = ""
                if abs(age) > 1e6:  # decades: stamps and this clock are not the same time base
                    hint = " (does the sim publish simulated time? then set use_sim_time:=true here)"
                self.skip(TOO_OLD, f"observation episode {msg.episode} step {msg.step} is {age:.3f} s old "
                          f"(max_observation_age {max_age} s): not answered{hint}")
                return None
        obs = np.frombuffer(msg.observation, dtype=np.float32)
        meta = self.actor.policy.meta
        if obs.shape[0] != meta.obs_dim:
            self.skip(WRONG_SIZE, f"observation from {msg.header.frame_id!r} has {obs.shape[0]} values, the actor "
                      f"({meta.env_id}, {self.actor.source}) expects {meta.obs_dim}: not answered")
            return None
        if not np.all(np.isfinite(obs)):
            self.skip(NON_FINITE, f"observation episode {msg.episode} step {msg.step} has NaN/inf: not answered")
            return None
        if msg.header.frame_id != meta.env_id and msg.header.frame_id not in self.warned_env:
            self.warned_env.add(msg.header.frame_id)  # resolved once: a task file given relative is no other env
            if not same_env(msg.header.frame_id, meta.env_id):
                self.logger.warning(f"observations come from {msg.header.frame_id!r}, the actor was trained "
                                    f"on {meta.env_id!r}; answering since the sizes match")
        return obs

    def act(self, obs: np.ndarray, scaler: ActionScaler | None = None, episode: int = 0) -> np.ndarray:
        """The action for `obs` in env units: the checkpoint's bounds, or `scaler`'s (an interface's)."""
        t0 = time.perf_counter()
        actor = self.actor
        if actor.takes_last_action:
            if episode != self.last_sent_episode:
                self.last_sent, self.last_sent_episode = np.zeros(actor.policy.meta.act_dim), episode
            obs = np.concatenate([obs, self.last_sent]).astype(np.float32)
        normalised = actor.exploration(obs, episode)
        self.last_sent = np.clip(normalised, -1.0, 1.0)
        action = (scaler or actor.policy.scaler).to_env(normalised)
        self.inference.add(time.perf_counter() - t0)
        return action

    def waiting(self) -> bool:
        """True while no actor came on actor_topic (policy_node started without a checkpoint):
        the input is not acted on, and counted as no_actor."""
        if self.actor is not None:
            return False
        self.skipped[NO_ACTOR] += 1
        return True

    def skip(self, reason: str, text: str) -> None:
        """Count an input not acted on; log `text` at most once a second per reason (not for episode ends)."""
        self.skipped[reason] += 1
        if reason == TERMINAL:
            return
        more = self.skip_log.due(reason, time.monotonic())
        if more is not None:
            self.logger.error(text + ReasonLog.since(more))

    # --- what is shown ---------------------------------------------------------------
    @property
    def not_answered(self) -> int:
        """Inputs not acted on for a fault (episode ends and waiting for an actor are none)."""
        return sum(n for reason, n in self.skipped.items() if reason not in (TERMINAL, NO_ACTOR))

    def check_stale(self, now: float) -> float | None:
        """Seconds since the last input at monotonic `now` (None before the first); logs going stale and back."""
        if self.last_input_at is None:
            return None
        silent = now - self.last_input_at
        if silent > self.params.stale_after and not self.stale:
            self.stale = True
            self.stale_episodes += 1
            self.logger.warning(f"stale input: no observation for {silent:.1f} s (is the sim running?)")
        elif silent <= self.params.stale_after and self.stale:
            self.stale = False
            self.logger.info("observations again: input no longer stale")
        return silent

    def statistics(self) -> dict:
        actor = self.actor
        reloader = actor.reloader if actor else None
        return {
            "env_id": actor.policy.meta.env_id if actor else "",
            "checkpoint": str(reloader.path) if reloader else self.params.checkpoint,
            "policy_version": self.policy_version, "answered": self.answered,
            "skipped": dict(self.skipped), "reloads": max(0, reloader.loads - 1) if reloader else 0,
            "stale_episodes": self.stale_episodes,
            "reload_failures": reloader.failures if reloader else 0,
            "last_reload_error": reloader.last_error if reloader else "",
            "exploration": self.params.exploration,
            "inference_backend": actor.exploration.backend if actor else "",
            **self.delivered.statistics(),
            "compute_us": self.compute.summary(1e6), "inference_us": self.inference.summary(1e6),
        }
