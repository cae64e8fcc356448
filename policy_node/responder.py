"""policy_node's reply to each input, apart from its ROS wiring (no rclpy; tests drive it in-process).

`Responder` checks each observation (terminal, too old, wrong size, non-finite: not answered,
counted by reason, logged per reason with a widening gap: ddpg_ros.ros.reason_log), replies with the action of the actor in
use (policy_node.actor_keeper) and its exploration (an actor that takes its last action gets
the one sent last in its episode, zero at its start, as envs.LastActionInObservation composes
it in training), and keeps what /diagnostics and the stats file show of it: the counts, the
compute and inference times, and whether the input went stale. Before the first actor comes
on actor_topic an input is not answered (counted as no_actor). Actions are scaled to the
interface's bounds or the local ones (policy_node.action_bounds), never to a message's: an actor
whose own bounds differ from the local ones is not answered with (actor_bounds), and an action
the actor gives as NaN/inf is not sent (non_finite_action). The node (policy_node.node) and the
standard topics (policy_node.standard_topics) wire it to ROS.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ddpg_ros.ddpg.action_scaler import ActionScaler
from ddpg_ros.envs import same_env
from ddpg_ros.interface.messages import NON_FINITE, TERMINAL, TOO_OLD, WRONG_SIZE, Composer, Rejected
from ddpg_ros.ros.reason_log import ReasonLog
from ddpg_ros.ros.stamps import stamp_ns
from ddpg_ros.ros.stats import Samples
from policy_node.action_bounds import LocalBounds
from policy_node.actor_keeper import ActorKeeper

NO_ACTOR = "no_actor"  # actor_topic set and no actor came yet: not answered, counted, not a fault
ACTOR_BOUNDS = "actor_bounds"  # the actor's action bounds are not the local ones: not answered with
NON_FINITE_ACTION = "non_finite_action"  # the actor gave NaN/inf: nothing sent


@dataclass(frozen=True)
class Reply:
    """An answer: the action in env units, the version of the actor that chose it, and whether
    that actor explores."""

    action: np.ndarray
    version: int
    exploratory: bool


class Responder:
    """Replies with `actors`' actor in use, under the limits of its parameters in force;
    `logger` has info/warning/error (the node's, or a logging.Logger); `clock_ns()` is the time
    the observations' stamps are compared with (the node's clock), read only when
    `max_observation_age` is set."""

    def __init__(self, actors: ActorKeeper, logger, clock_ns: Callable[[], int]):
        self.actors, self.logger, self.clock_ns = actors, logger, clock_ns
        self.last_sent, self.last_sent_episode = None, None  # the last action, for actors that take it
        self.warned_env: set[str] = set()
        self.bounds = LocalBounds()
        self.answered = 0
        self.skipped = Counter()
        self.skip_log = ReasonLog()
        self.compute = Samples(20_000)    # input in to action chosen, seconds
        self.inference = Samples(20_000)  # the actor (and noise) alone, seconds
        self.last_input_at: float | None = None  # monotonic: an Observation, or any standard topic
        self.stale = False
        self.stale_episodes = 0  # times the input went stale

    # --- the hot path --------------------------------------------------------------
    def respond(self, msg) -> Reply | None:
        """The reply to an Observation message, in the local bounds, or None when it is not to be
        answered (counted by reason)."""
        t0 = time.perf_counter()
        obs = self._checked(msg)
        return None if obs is None else self._reply(obs, None, msg.episode, t0)

    def respond_composed(self, composer: Composer, scaler: ActionScaler | None) -> Reply | None:
        """The reply to the observation `composer` makes now of the standard topics' newest
        inputs, in `scaler`'s bounds (an interface's; None: the local ones), or None when it
        cannot be acted on (counted by reason)."""
        t0 = time.perf_counter()
        if self._waiting():
            return None
        try:
            obs = composer.compose(time.monotonic())
        except Rejected as exc:
            self._skip(exc.reason, str(exc))
            return None
        return self._reply(obs, scaler, 0, t0)

    def local_scaler(self) -> ActionScaler | None:
        """The local bounds of the actor in use (None where there are none to be had); the first call
        for an actor with no checkpoint file makes its env (policy_node.action_bounds)."""
        self.bounds.check(self.actors.actor)
        return self.bounds.scaler

    def note_input(self, now: float) -> None:
        """An input came at monotonic `now` (any standard topic; an Observation notes itself)."""
        self.last_input_at = now

    def _reply(self, obs: np.ndarray, scaler: ActionScaler | None, episode: int, t0: float) -> Reply | None:
        actor = self.actors.actor
        if not self.bounds.check(actor):
            self._skip(ACTOR_BOUNDS, f"actor {actor.source} not answered with: {self.bounds.refusal}")
            return None
        normalised = self._act(obs, episode)
        if normalised is None:
            return None
        action = (scaler or self.bounds.scaler).to_env(normalised)
        self.answered += 1
        self.compute.add(time.perf_counter() - t0)
        return Reply(action, actor.version, actor.exploration.exploratory)

    def _checked(self, msg) -> np.ndarray | None:
        self.note_input(time.monotonic())
        if self._waiting():
            return None
        if msg.terminated or msg.truncated:
            self.skipped[TERMINAL] += 1
            return None
        if self._too_old(msg):
            return None
        obs = np.frombuffer(msg.observation, dtype=np.float32)
        actor = self.actors.actor
        meta = actor.policy.meta
        if obs.shape[0] != meta.obs_dim:
            self._skip(WRONG_SIZE, f"observation from {msg.header.frame_id!r} has {obs.shape[0]} values, the actor "
                       f"({meta.env_id}, {actor.source}) expects {meta.obs_dim}: not answered")
            return None
        if not np.all(np.isfinite(obs)):
            self._skip(NON_FINITE, f"observation episode {msg.episode} step {msg.step} has NaN/inf: not answered")
            return None
        if msg.header.frame_id != meta.env_id and msg.header.frame_id not in self.warned_env:
            self.warned_env.add(msg.header.frame_id)  # resolved once: a task file given relative is no other env
            if not same_env(msg.header.frame_id, meta.env_id):
                self.logger.warning(f"observations come from {msg.header.frame_id!r}, the actor was trained "
                                    f"on {meta.env_id!r}; answering since the sizes match")
        return obs

    def _too_old(self, msg) -> bool:
        """Whether `msg` is older than max_observation_age by the clock (counted and logged if so)."""
        max_age = self.actors.params.max_observation_age
        if max_age <= 0:
            return False
        age = (self.clock_ns() - stamp_ns(msg.header.stamp)) * 1e-9
        if age <= max_age:
            return False
        hint = ""
        if abs(age) > 1e6:  # decades: stamps and this clock are not the same time base
            hint = " (does the sim publish simulated time? then set use_sim_time:=true here)"
        self._skip(TOO_OLD, f"observation episode {msg.episode} step {msg.step} is {age:.3f} s old "
                   f"(max_observation_age {max_age} s): not answered{hint}")
        return True

    def _act(self, obs: np.ndarray, episode: int) -> np.ndarray | None:
        """The actor's action for `obs` in [-1, 1] (its exploration's), or None where it is not
        finite (counted, and not the last action an actor that takes it is given)."""
        t0 = time.perf_counter()
        actor = self.actors.actor
        if actor.takes_last_action:
            if episode != self.last_sent_episode:
                self.last_sent, self.last_sent_episode = np.zeros(actor.policy.meta.act_dim), episode
            obs = np.concatenate([obs, self.last_sent]).astype(np.float32)
        normalised = actor.exploration(obs, episode)
        self.inference.add(time.perf_counter() - t0)
        if not all(map(math.isfinite, normalised.tolist())):  # 0.17 us for 6 values; np.isfinite's all() 1.5 us
            self._skip(NON_FINITE_ACTION, f"actor {actor.source} gave the action {normalised.tolist()} in episode "
                       f"{episode}: nothing sent")
            return None
        self.last_sent = np.clip(normalised, -1.0, 1.0)
        return normalised

    def _waiting(self) -> bool:
        """True while no actor came on actor_topic (policy_node started without a checkpoint):
        the input is not acted on, and counted as no_actor."""
        if self.actors.actor is not None:
            return False
        self.skipped[NO_ACTOR] += 1
        return True

    def _skip(self, reason: str, text: str) -> None:
        """Count an input not acted on; log `text` when its reason is due (ReasonLog; not for episode ends)."""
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
        stale_after = self.actors.params.stale_after
        if silent > stale_after and not self.stale:
            self.stale = True
            self.stale_episodes += 1
            self.logger.warning(f"stale input: no observation for {silent:.1f} s (is the sim running?)")
        elif silent <= stale_after and self.stale:
            self.stale = False
            self.logger.info("observations again: input no longer stale")
        return silent

    def statistics(self) -> dict:
        """The answers' part of /diagnostics and the stats file: the counts and the times."""
        return {"answered": self.answered, "skipped": dict(self.skipped), "stale_episodes": self.stale_episodes,
                "compute_us": self.compute.summary(1e6), "inference_us": self.inference.summary(1e6)}
