"""Data that cannot poison training: NaN, inf and extreme rewards, observations and actions among
good data (written by rosbags, an independent writer) are dropped and counted, and the rest is
read and trained on; a bag is read a bounded part at a time."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from ddpg_ros.bags import BagIngestor, BagWriter, load_transitions, loop_summaries
from ddpg_ros.bags.mcap_scan import McapScanner
from helpers.bags_support import ACT, OBS, typestore

ENV = "Pendulum-v1"  # obs 3, act 1: the trainer learns from the bag on it
LENGTH = 60  # steps per episode, each episode truncated at its last observation
NAN, INF = float("nan"), float("inf")
# (episode, step): what is bad about that observation or the action answering it.
BAD_OBSERVATIONS = {(0, 5): [0.1, NAN, 0.2], (1, 7): [1e30, 0.0, 0.0]}  # each spoils 2 transitions
BAD_REWARDS = {(0, 10): INF, (1, 20): -INF, (2, 30): 1e12}  # a reward spoils the transition into it
BAD_ACTIONS = {(0, 15): [NAN], (2, 3): [-INF]}
SPOILED = {(0, 4), (0, 5), (1, 6), (1, 7), (0, 9), (1, 19), (2, 29), (0, 15), (2, 3)}  # transitions from these


def _observation(e: int, t: int) -> tuple[np.ndarray, float]:
    good = np.array([math.cos(0.1 * t), math.sin(0.1 * t), 0.01 * (t - e)], np.float32)
    return np.asarray(BAD_OBSERVATIONS.get((e, t), good), np.float32), BAD_REWARDS.get((e, t), -0.1 * t if t else 0.0)


def _messages(episodes: int):
    """(topic, type, message, time ns) of a loop of `episodes`, each observation followed by its action."""
    types = typestore().types
    header = types["std_msgs/msg/Header"]
    stamp = types["builtin_interfaces/msg/Time"]
    now = 1_000_000_000
    for e in range(episodes):
        for t in range(LENGTH + 1):
            obs, reward = _observation(e, t)
            h = header(stamp=stamp(sec=e, nanosec=t), frame_id=ENV)
            yield "/observation", OBS, types[OBS](header=h, episode=e, step=t, observation=obs, reward=np.float32(reward),
                                                  terminated=False, truncated=t == LENGTH, fallback_action=False), now
            if t < LENGTH:
                action = np.asarray(BAD_ACTIONS.get((e, t), [0.5 - 0.01 * t]), np.float32)
                yield "/action", ACT, types[ACT](header=h, episode=e, step=t, action=action, policy_version=1,
                                                 exploratory=True), now + 500_000
            now += 1_000_000


def _rosbags_bag(path: Path, episodes: int = 3) -> Path:
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = typestore()
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connections = {}
        for topic, type_name, msg, now in _messages(episodes):
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, type_name, typestore=store)
            writer.write(connections[topic], now, bytes(store.serialize_cdr(msg, type_name)))
    return path


def _recorded_values(path: Path) -> int:
    """The non-finite or extreme values the bag holds, read back by the mcap library."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    bad = 0
    with open(next(path.glob("*.mcap")), "rb") as f:
        for _, _, _, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            values = list(msg.observation) + [msg.reward] if hasattr(msg, "reward") else list(msg.action)
            bad += sum(not abs(v) <= 1e9 for v in values)
    return bad


def test_transitions_with_nan_inf_or_extreme_values_are_dropped_and_counted(tmp_path):
    bag = _rosbags_bag(tmp_path / "bag")
    assert _recorded_values(bag) == 7  # the bag holds them all: it is the reader that drops them
    transitions, stats = load_transitions([bag])
    kept = {(int(e), int(t)) for e, t in zip(transitions.episode, transitions.step)}
    assert kept == {(e, t) for e in range(3) for t in range(LENGTH)} - SPOILED
    assert stats.join.unusable_values == len(SPOILED) and stats.transitions == 3 * LENGTH - len(SPOILED)
    for array in (transitions.obs, transitions.actions, transitions.rewards, transitions.next_obs):
        assert np.all(np.isfinite(array)) and np.all(np.abs(array) <= 1e9)
    (line,) = loop_summaries(stats.streams)
    assert line.endswith(f", {len(SPOILED)} transitions with NaN, inf or values past 1e+09"), line
    assert f"{len(SPOILED)} transitions with NaN" in stats.summary()
    ingestor = BagIngestor([bag], batch_bytes=1)  # incrementally, a chunk at a time: the same
    assert len(ingestor.poll()) + len(ingestor.close()) == len(transitions)
    assert ingestor.stats.join.unusable_values == len(SPOILED)


def test_trainer_bags_trains_on_the_rest_and_says_how_many_it_dropped(tmp_path, trainer):
    bag = _rosbags_bag(tmp_path / "bag", episodes=6)
    out = tmp_path / "run"
    result = trainer("bags", str(bag), "--updates", "200", "--log-every", "50", "--batch-size", "64",
                     "--out", str(out), "--threads", "1", "--no-progress")
    assert result.returncode == 0, result.stdout + result.stderr
    assert f"trainer: loop /: {6 * LENGTH - len(SPOILED)} transitions;" in result.stdout
    assert f", {len(SPOILED)} transitions with NaN, inf or values past 1e+09" in result.stdout
    with (out / "train_stats.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 and all(math.isfinite(float(r[k])) for r in rows for k in ("critic_loss", "actor_loss", "q_mean"))


def test_a_scan_holds_at_most_its_bytes_and_the_next_one_goes_on(tmp_path):
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    store = typestore()
    with BagWriter(tmp_path / "bag", chunk_size=4096) as writer:
        for topic, type_name, msg, now in _messages(3):
            writer.write(topic, type_name, bytes(store.serialize_cdr(msg, type_name)), now)
    path = next((tmp_path / "bag").glob("*.mcap"))
    with open(path, "rb") as f:
        chunks = sum(isinstance(record, Chunk) for record in StreamReader(f, emit_chunks=True).records)
    assert chunks >= 5
    scanner, scans, messages = McapScanner(path), 0, 0
    while True:
        result = scanner.scan(max_bytes=1)  # each scan stops after its first chunk
        scans += 1
        messages += sum(len(block) for block in result.blocks)
        assert result.chunks_read <= 1 and not result.problems
        if not result.more:
            break
    assert scanner.finished and scans >= chunks and messages == 3 * (2 * LENGTH + 1)
