"""Joining observations with the actions that answer them into transitions (s, a, r, s', terminated).

Keys are (episode, step). The transition from step t of episode e needs observation (e, t),
the action answering it, (e, t), and observation (e, t + 1), which carries the reward r and
the flags of the state it reached. An observation that is terminated or truncated ends its
episode: nothing leaves it (the next observation is the reset, step 0, reward 0, of a new
episode). `terminated` stops bootstrapping; a truncated next state does not, so it is kept
apart (`next_truncated`) and never folded into `terminated`. An observation the sim reached
with its fallback action (a deadline miss) makes no transition from its predecessor: the
action recorded for that step, if one came late, is not the action that was applied.

Whatever cannot be joined is counted: observation steps missing inside an episode
(dropped), observations with no answering action, steps the fallback drove, actions with no
observation, duplicates and episode tails left open when the recording ended. A transition
whose observation, action, reward or next observation holds a NaN, an inf or a value past
MAX_MAGNITUDE is dropped and counted too: anyone on the ROS domain can publish observations,
and one such value is enough to turn the critic's loss, and every actor after it, into NaN. In incremental
use (a growing bag) rows that may still be joined by later data are handed back as pending,
not counted: episode tails, and rows waiting for a partner the recorder wrote late.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import ClassVar

import numpy as np


# The recorder's reorder window, in a loop's rows: the incremental join lets an observation wait
# for its action while fewer than this many later observations of its loop have been read. The recorder writes
# each topic in order but not the topics in one order (one executor, a queue per subscription):
# for two lockstep loops at ~450 steps/s each it wrote actions up to 1962 messages (both loops,
# both topics: ~500-1000 of the loop's steps) after the observation they answer. 4096 is
# twice the worst; it bounds what a poll holds, and a truly lost action is counted 4096 steps on.
REORDER_WINDOW = 4096

# The largest magnitude of a recorded value trained on. A reading of a joint, a sensor or a reward
# is far below it (MuJoCo velocities clipped at 10 in Hopper-v5, rewards of tens a step), and a
# reward far above it poisons the critic: Q ~ r / (1 - gamma) is 100 r at gamma 0.99, and its
# squared TD error overflows float32 (3.4e38) from r ~ 1.8e17, making the loss and every update inf/NaN.
MAX_MAGNITUDE = 1e9


class _Table:
    """Rows of one kind of message, a column per field; its vector field (`VECTOR`, the
    observation or the action) is 2-D, (rows, width)."""

    VECTOR: ClassVar[str]
    DTYPES: ClassVar[dict[str, type]]  # each column's

    def __len__(self) -> int:
        return len(self.episode)

    @property
    def width(self) -> int:
        return getattr(self, self.VECTOR).shape[1]

    @classmethod
    def empty(cls, width: int):
        return cls(**{name: np.zeros((0, width) if name == cls.VECTOR else 0, dtype)
                      for name, dtype in cls.DTYPES.items()})


@dataclass
class ObservationTable(_Table):
    episode: np.ndarray
    step: np.ndarray
    observation: np.ndarray  # (n, obs_dim)
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    fallback_action: np.ndarray  # the sim's fallback, not an answer, led here
    stamp_ns: np.ndarray  # header.stamp

    VECTOR: ClassVar[str] = "observation"
    DTYPES: ClassVar[dict[str, type]] = {
        "episode": np.uint32, "step": np.uint32, "observation": np.float32, "reward": np.float32,
        "terminated": bool, "truncated": bool, "fallback_action": bool, "stamp_ns": np.int64,
    }


@dataclass
class ActionTable(_Table):
    episode: np.ndarray
    step: np.ndarray
    action: np.ndarray  # (n, act_dim), env units
    policy_version: np.ndarray
    exploratory: np.ndarray
    stamp_ns: np.ndarray

    VECTOR: ClassVar[str] = "action"
    DTYPES: ClassVar[dict[str, type]] = {
        "episode": np.uint32, "step": np.uint32, "action": np.float32, "policy_version": np.uint32,
        "exploratory": bool, "stamp_ns": np.int64,
    }


def take_rows(table, rows: np.ndarray):
    return type(table)(**{f.name: getattr(table, f.name)[rows] for f in fields(table)})


def concat_tables(tables: list):
    present = [t for t in tables if t is not None]
    tables = [t for t in present if len(t)]  # empty ones may have unknown (0) vector widths
    if not tables:
        return present[0] if present else None
    if len(tables) == 1:
        return tables[0]
    return type(tables[0])(**{f.name: np.concatenate([getattr(t, f.name) for t in tables]) for f in fields(tables[0])})


@dataclass
class Transitions:
    obs: np.ndarray  # float32 (n, obs_dim)
    actions: np.ndarray  # float32 (n, act_dim), as recorded (env units)
    rewards: np.ndarray  # float32 (n,)
    next_obs: np.ndarray  # float32 (n, obs_dim)
    terminated: np.ndarray  # bool (n,): no bootstrapping from next_obs
    next_truncated: np.ndarray  # bool (n,): the episode was cut by a time limit at next_obs (bootstraps)
    episode: np.ndarray  # uint32 (n,)
    step: np.ndarray  # uint32 (n,): step of obs
    policy_version: np.ndarray  # uint32 (n,)
    exploratory: np.ndarray  # bool (n,)
    # uint32 (n,): the recorded loop each came from (BagIngestor's stream number, one per bag and
    # namespace), as a fleet's loops share (episode, step) keys; 0 for all where not given.
    stream: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.stream is None:
            self.stream = np.zeros(len(self.rewards), np.uint32)

    def __len__(self) -> int:
        return len(self.rewards)

    @classmethod
    def empty(cls, obs_dim: int = 0, act_dim: int = 0) -> "Transitions":
        f32 = np.float32
        return cls(
            np.zeros((0, obs_dim), f32), np.zeros((0, act_dim), f32), np.zeros(0, f32), np.zeros((0, obs_dim), f32),
            np.zeros(0, bool), np.zeros(0, bool), np.zeros(0, np.uint32), np.zeros(0, np.uint32),
            np.zeros(0, np.uint32), np.zeros(0, bool),
        )

    @classmethod
    def concatenate(cls, parts: list["Transitions"]) -> "Transitions":
        parts = [p for p in parts if len(p)]
        if not parts:
            return cls.empty()
        if len(parts) == 1:
            return parts[0]
        return cls(**{f.name: np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(cls)})

    def rows(self, index: np.ndarray) -> "Transitions":
        """The transitions at `index` (indices or a mask)."""
        return type(self)(**{f.name: getattr(self, f.name)[index] for f in fields(self)})

    def usable(self) -> np.ndarray:
        """Which transitions hold only finite values within MAX_MAGNITUDE (s, a, r and s')."""
        def within(values: np.ndarray) -> np.ndarray:
            return np.abs(values) <= MAX_MAGNITUDE  # False for NaN and inf
        return (within(self.rewards) & within(self.obs).all(axis=1) & within(self.next_obs).all(axis=1)
                & within(self.actions).all(axis=1))

    def replay_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(obs, actions, rewards, next_obs, terminated as float32), ReplayBuffer.add_batch's order.

        Actions stay in env units: normalise them first (ddpg_ros.ddpg.action_scaler.ActionScaler.to_normalised).
        """
        return self.obs, self.actions, self.rewards, self.next_obs, self.terminated.astype(np.float32)


@dataclass
class JoinStats:
    transitions: int = 0
    episodes_terminated: int = 0  # episodes that ended in a terminal state
    episodes_truncated: int = 0  # episodes cut by a time limit
    dropped_observations: int = 0  # steps missing inside episodes (gaps in the step numbers)
    observations_without_action: int = 0  # no answering action, so no transition from them
    fallback_steps: int = 0  # the next observation came from the sim's fallback action
    actions_without_observation: int = 0
    duplicate_observations: int = 0
    duplicate_actions: int = 0
    open_episode_tails: int = 0  # last observation of an episode cut off by the end of the recording
    unusable_values: int = 0  # transitions dropped for a NaN, inf or value past MAX_MAGNITUDE (Transitions.usable)

    def add(self, other: "JoinStats") -> None:
        for f in fields(self):
            setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))

    def outcome(self) -> str:
        return (f"{self.transitions} transitions; episodes: {self.episodes_terminated} terminated, "
                f"{self.episodes_truncated} truncated, {self.open_episode_tails} open at the end")

    def losses(self) -> str:
        return (f"losses: {self.dropped_observations} dropped observations, {self.observations_without_action} "
                f"observations without action, {self.fallback_steps} steps the sim's fallback drove, "
                f"{self.actions_without_observation} actions without observation, "
                f"{self.duplicate_observations + self.duplicate_actions} duplicates, "
                f"{self.unusable_values} transitions with NaN, inf or values past {MAX_MAGNITUDE:g}")


@dataclass
class JoinResult:
    transitions: Transitions
    stats: JoinStats
    pending_observations: ObservationTable | None = None
    pending_actions: ActionTable | None = None


def _keys(episode: np.ndarray, step: np.ndarray) -> np.ndarray:
    return (episode.astype(np.uint64) << np.uint64(32)) | step.astype(np.uint64)


def _dedupe(keys: np.ndarray) -> tuple[np.ndarray, int]:
    """Row order sorting by key with the first occurrence of each key kept; number dropped."""
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    first = np.ones(len(order), dtype=bool)
    first[1:] = sorted_keys[1:] != sorted_keys[:-1]
    return order[first], int((~first).sum())


def _lookup(sorted_keys: np.ndarray, wanted: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(index into sorted_keys, found) for each wanted key."""
    if len(sorted_keys) == 0:
        return np.zeros(len(wanted), np.int64), np.zeros(len(wanted), bool)
    index = np.minimum(np.searchsorted(sorted_keys, wanted), len(sorted_keys) - 1)
    return index, sorted_keys[index] == wanted


@dataclass
class _Links:
    """How each observation row (sorted by key, duplicates dropped) connects to the other rows."""

    ends: np.ndarray  # terminated or truncated: nothing leaves it
    next_index: np.ndarray  # row of the observation one step later (valid where has_next)
    has_next: np.ndarray
    action_index: np.ndarray  # row of the answering action (valid where has_action)
    has_action: np.ndarray
    next_by_fallback: np.ndarray  # the next observation came from the sim's fallback action
    later_in_episode: np.ndarray  # a later step of its episode is here (without a next, it sits before a gap)

    @property
    def makes_transition(self) -> np.ndarray:
        return ~self.ends & self.has_next & self.has_action & ~self.next_by_fallback


def join_transitions(
    observations: ObservationTable, actions: ActionTable, final: bool = True, keep_episodes: int = 2,
    reorder_window: int = REORDER_WINDOW,
) -> JoinResult:
    """All transitions these observations and actions make.

    final=False (a growing bag): rows of the newest `keep_episodes` episodes that could still be
    joined by data yet to come are returned as pending instead of being counted as losses, and
    so is every row from the first one still waiting for a late partner (`_reorder_cut`).
    """
    stats = JoinStats()
    obs, obs_keys, stats.duplicate_observations = _sorted_unique(observations)
    act, act_keys, stats.duplicate_actions = _sorted_unique(actions)
    links = _link(obs, obs_keys, act_keys)
    _, act_has_obs = _lookup(obs_keys, act_keys)
    # Episodes above this one may still receive rows (incremental use); None when nothing will.
    still_open_above = None if final else _newest_episode(obs, act) - keep_episodes
    pending_obs = _pending_observations(obs, links, still_open_above)
    act_for_pending = np.zeros(len(act), dtype=bool)
    if not final:
        cut = _reorder_cut(obs_keys, act_keys, links, act_has_obs, reorder_window)
        if cut is not None:
            pending_obs |= obs_keys >= cut
            act_for_pending |= ~act_has_obs & (act_keys >= cut)
    _count_observation_outcomes(obs, links, ~pending_obs, stats)
    transitions = _transitions_made(obs, act, links, ~pending_obs)
    usable = transitions.usable()
    stats.unusable_values = int((~usable).sum())
    if stats.unusable_values:
        transitions = transitions.rows(usable)
    stats.transitions = len(transitions)

    # Actions: matched to a settled observation are used up (or counted with it); an action whose
    # observation is missing is a loss unless that observation may still arrive.
    if still_open_above is None:
        stats.actions_without_observation = int((~act_has_obs).sum())
        return JoinResult(transitions, stats)
    act_for_pending[links.action_index[pending_obs & links.has_action]] = True
    act_for_pending |= ~act_has_obs & (act.episode.astype(np.int64) > still_open_above)
    stats.actions_without_observation = int((~act_has_obs & ~act_for_pending).sum())
    return JoinResult(
        transitions,
        stats,
        take_rows(obs, np.flatnonzero(pending_obs)),
        take_rows(act, np.flatnonzero(act_for_pending)),
    )


def _reorder_cut(obs_keys: np.ndarray, act_keys: np.ndarray, links: _Links, act_has_obs: np.ndarray,
                 window: int) -> np.uint64 | None:
    """The first key still waiting for a late partner, or None. Waiting, among the newest `window`
    rows of its kind: an unanswered observation; the newest observation (its next is yet to
    come, though the actions may be episodes ahead); an action without observation newer than
    every observation here (one older is the late answer to a deadline miss whose observation
    was settled: 247 and 265 of 3847 and 3582 steps in a 2-loop demo bag, too many to wait on).
    Rows from it on wait with it, so that a waiting observation keeps the next one it needs."""
    waiting_obs = ~links.ends & links.has_next & ~links.has_action & ~links.next_by_fallback
    waiting_act = ~act_has_obs
    if len(obs_keys):
        waiting_obs[-1] |= ~links.ends[-1]
        waiting_act &= act_keys > obs_keys[-1]
    waiting_obs[: max(len(obs_keys) - window, 0)] = False
    waiting_act[: max(len(act_keys) - window, 0)] = False
    waiting = np.concatenate([obs_keys[waiting_obs], act_keys[waiting_act]])
    return waiting.min() if len(waiting) else None


def _sorted_unique(table):
    """The table's rows sorted by (episode, step), first occurrence of each key kept; their keys;
    the number of duplicates dropped."""
    keys = _keys(table.episode, table.step)
    order, duplicates = _dedupe(keys)
    return take_rows(table, order), keys[order], duplicates


def _link(obs: ObservationTable, obs_keys: np.ndarray, act_keys: np.ndarray) -> _Links:
    next_index, has_next = _lookup(obs_keys, obs_keys + np.uint64(1))
    has_next &= obs.step != np.uint32(0xFFFFFFFF)  # the key + 1 would be step 0 of the next episode
    action_index, has_action = _lookup(act_keys, obs_keys)
    later_in_episode = np.zeros(len(obs), dtype=bool)
    later_in_episode[:-1] = obs.episode[1:] == obs.episode[:-1]  # rows are sorted by (episode, step)
    return _Links(
        ends=obs.terminated | obs.truncated,
        next_index=next_index,
        has_next=has_next,
        action_index=action_index,
        has_action=has_action,
        next_by_fallback=has_next & obs.fallback_action[next_index],
        later_in_episode=later_in_episode,
    )


def _newest_episode(obs: ObservationTable, act: ActionTable) -> int:
    newest = int(obs.episode.max()) if len(obs) else 0
    if len(act):
        newest = max(newest, int(act.episode.max()))
    return newest


def _pending_observations(obs: ObservationTable, links: _Links, still_open_above: int | None) -> np.ndarray:
    """Rows that later data may still join (none when `still_open_above` is None: the data is final).

    Only episode tails wait: a row whose successor is here but whose action is not is settled
    as unanswered (the recorder writes an action before the observation it causes, so a
    later chunk would hardly bring it), and a row before a gap (a later step is here) as
    dropped, which keeps every row joined at most once. Held, the row before a gap was
    counted an open tail at the end (its later steps settled without it).
    """
    if still_open_above is None:
        return np.zeros(len(obs), dtype=bool)
    tail = ~links.ends & ~links.has_next & ~links.later_in_episode
    return tail & (obs.episode.astype(np.int64) > still_open_above)


def _count_observation_outcomes(obs: ObservationTable, links: _Links, settled: np.ndarray, stats: JoinStats) -> None:
    """Episode ends and the losses among the settled rows, into `stats`."""
    ends, has_next = links.ends, links.has_next
    stats.episodes_terminated = int((obs.terminated & settled).sum())
    stats.episodes_truncated = int((obs.truncated & ~obs.terminated & settled).sum())
    # An episode's last recorded row gets no action when the recording stops; that is a tail, not a loss.
    unanswered = ~ends & ~links.has_action & ~links.next_by_fallback & has_next & settled
    stats.observations_without_action = int(unanswered.sum())
    stats.fallback_steps = int((~ends & links.next_by_fallback & settled).sum())
    # A row with no successor but a later step in its episode sits before a gap of dropped steps.
    before_gap = ~ends & ~has_next & links.later_in_episode & settled
    gap_sizes = obs.step[1:][before_gap[:-1]].astype(np.int64) - obs.step[:-1][before_gap[:-1]] - 1
    stats.dropped_observations = int(gap_sizes.sum())
    stats.open_episode_tails = int((~ends & ~has_next & ~links.later_in_episode & settled).sum())


def _transitions_made(obs: ObservationTable, act: ActionTable, links: _Links, settled: np.ndarray) -> Transitions:
    rows = np.flatnonzero(links.makes_transition & settled)
    nxt = links.next_index[rows]
    act_rows = links.action_index[rows]
    return Transitions(
        obs=obs.observation[rows],
        actions=act.action[act_rows],
        rewards=obs.reward[nxt],
        next_obs=obs.observation[nxt],
        terminated=obs.terminated[nxt],
        next_truncated=obs.truncated[nxt] & ~obs.terminated[nxt],
        episode=obs.episode[rows],
        step=obs.step[rows],
        policy_version=act.policy_version[act_rows],
        exploratory=act.exploratory[act_rows],
    )
