"""Helpers for the bag tests: CDR bytes made by a serializer that is not ours (rosbags'),
and a synthetic control loop to record.

The loop is deterministic so expected transitions can be computed independently: in
episode e, observation t has values obs_value(e, t), reward reward_value(e, t) (0 at t = 0),
and the action answering it act_value(e, t). Loops of one fleet (`loop` k) have the same keys
and other values: each value says which loop it belongs to (loop_of).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ddpg_ros.bags import rosbags_typestore

MSGS_DIR = Path(__file__).resolve().parents[2] / "msgs_schema" / "ddpg_ros_msgs" / "msg"  # the repository's own
OBS = "ddpg_ros_msgs/msg/Observation"
ACT = "ddpg_ros_msgs/msg/Action"
OBS_DIM = 3
ACT_DIM = 2


typestore = functools.lru_cache(maxsize=1)(rosbags_typestore)  # one per test session


LOOP_STRIDE = 100_000.0  # observation values of loop k are k * this + ...: episodes < 100, steps < 1000
ACTION_LOOP_STRIDE = 100.0  # and its actions k * this + ... (> the actions' own spread for e < 50)


def obs_value(e: int, t: int, dim: int = OBS_DIM, loop: int = 0) -> np.ndarray:
    return (np.arange(dim, dtype=np.float32) + LOOP_STRIDE * loop + 1000.0 * e + t).astype(np.float32)


def act_value(e: int, t: int, dim: int = ACT_DIM, loop: int = 0) -> np.ndarray:
    return (np.arange(dim, dtype=np.float32) * 0.5 + ACTION_LOOP_STRIDE * loop - e - 0.01 * t).astype(np.float32)


def reward_value(e: int, t: int, loop: int = 0) -> float:
    return 0.0 if t == 0 else float(np.float32(-0.25 * t - e - 1000.0 * loop))


def loop_of(observation: np.ndarray) -> int:
    """The loop an observation of obs_value belongs to."""
    return int(observation[0] // LOOP_STRIDE)


def obs_cdr(e: int, t: int, *, terminated=False, truncated=False, fallback_action=False, dim: int = OBS_DIM,
            frame_id="Synthetic-v0", values: np.ndarray | None = None, loop: int = 0) -> bytes:
    store = typestore()
    header = store.types["std_msgs/msg/Header"](
        stamp=store.types["builtin_interfaces/msg/Time"](sec=e, nanosec=t), frame_id=frame_id
    )
    msg = store.types[OBS](
        header=header, episode=e, step=t, observation=obs_value(e, t, dim, loop) if values is None else values,
        reward=np.float32(reward_value(e, t, loop)),
        terminated=terminated, truncated=truncated, fallback_action=fallback_action,
    )
    return bytes(store.serialize_cdr(msg, OBS))


def act_cdr(e: int, t: int, *, dim: int = ACT_DIM, version: int = 7, loop: int = 0) -> bytes:
    store = typestore()
    header = store.types["std_msgs/msg/Header"](
        stamp=store.types["builtin_interfaces/msg/Time"](sec=e, nanosec=t), frame_id=""
    )
    msg = store.types[ACT](
        header=header, episode=e, step=t, action=act_value(e, t, dim, loop), policy_version=version, exploratory=True
    )
    return bytes(store.serialize_cdr(msg, ACT))


@dataclass
class Episode:
    length: int  # observations 0..length; the last one ends the episode
    end: str = "truncated"  # "terminated" | "truncated" | "open" (recording stops mid-episode)


@dataclass
class Loop:
    """A recorded loop: the messages in recording order, as (topic, type, cdr, time_ns)."""

    messages: list[tuple[str, str, bytes, int]] = field(default_factory=list)
    expected: list[tuple[int, int]] = field(default_factory=list)  # (episode, step) of each transition


def make_loop(
    episodes: list[Episode],
    *,
    namespace: str = "",
    drop_obs: set[tuple[int, int]] = frozenset(),
    drop_act: set[tuple[int, int]] = frozenset(),
    fallback: set[tuple[int, int]] = frozenset(),
    start_ns: int = 1_000_000_000,
    period_ns: int = 1_000_000,
    dim: int = OBS_DIM,
    act_dim: int = ACT_DIM,
    loop_index: int = 0,
) -> Loop:
    """`loop_index`: which loop of a fleet this is (its values, not its keys: every loop counts
    episodes and steps from 0)."""
    loop = Loop()
    now = start_ns
    for e, ep in enumerate(episodes):
        for t in range(ep.length + 1):
            last = t == ep.length
            terminated = last and ep.end == "terminated"
            truncated = last and ep.end == "truncated"
            if (e, t) not in drop_obs:
                data = obs_cdr(e, t, terminated=terminated, truncated=truncated, fallback_action=(e, t) in fallback, dim=dim,
                               loop=loop_index)
                loop.messages.append((f"{namespace}/observation", OBS, data, now))
            now += period_ns // 2
            if not last:
                if (e, t) not in drop_act:
                    loop.messages.append((f"{namespace}/action", ACT, act_cdr(e, t, dim=act_dim, loop=loop_index), now))
                if not {(e, t), (e, t + 1)} & drop_obs and (e, t) not in drop_act and (e, t + 1) not in fallback:
                    loop.expected.append((e, t))
            now += period_ns - period_ns // 2
    return loop


def write_loop(writer, loop: Loop) -> None:
    for topic, type_name, data, stamp in loop.messages:
        writer.write(topic, type_name, data, stamp)


def reacher_bag(path: Path, episodes: int = 2, length: int = 300) -> Path:
    """A synthetic loop with Reacher-v5's sizes (obs 10, act 2), written with our writer."""
    from ddpg_ros.bags import BagWriter

    with BagWriter(path, chunk_size=4096) as writer:
        write_loop(writer, make_loop([Episode(length, "truncated")] * episodes, dim=10))
    return path
