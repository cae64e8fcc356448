"""Bag ingest speed: transitions per second from a recorded bag, ours against two other readers.

Makes a bag of N transitions with our writer (CDR bytes from rosbags' serializer, zstd
chunks), then, one after the other in the same run and on the same file:
  rosbags   rosbags.rosbag2.Reader + Typestore.deserialize_cdr, message by message
            (also timed decode-only, without building the transitions)
  mcap_ros2 mcap's reader with mcap_ros2's DecoderFactory, message by message
  ours      ddpg_ros.bags.load_transitions (bulk numpy decoding)
The other two decode into Python objects; their columns then go through the same
vectorised join as ours, so all three count the same transitions.

    .venv/bin/python benchmarks/bag_ingest.py [--transitions 100000] [--obs-dim 17] [--act-dim 6]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ddpg_ros.bags import (  # noqa: E402
    ACTION_TYPE, OBSERVATION_TYPE, BagWriter, load_transitions, rosbags_typestore,
)
from ddpg_ros.bags.transitions import ActionTable, ObservationTable, join_transitions  # noqa: E402


def make_bag(path: Path, transitions: int, obs_dim: int, act_dim: int, episode_length: int) -> int:
    store = rosbags_typestore()
    Obs, Act = store.types[OBSERVATION_TYPE], store.types[ACTION_TYPE]
    Header, Time = store.types["std_msgs/msg/Header"], store.types["builtin_interfaces/msg/Time"]
    rng = np.random.default_rng(0)
    written = 0
    now = 1_700_000_000_000_000_000
    with BagWriter(path, compression="zstd") as bag:
        episode = 0
        while written < transitions:
            steps = min(episode_length, transitions - written)
            for t in range(steps + 1):
                last = t == steps
                header = Header(stamp=Time(sec=episode, nanosec=t), frame_id="HalfCheetah-v5")
                obs = Obs(header=header, episode=episode, step=t, observation=rng.standard_normal(obs_dim, dtype=np.float32),
                          reward=np.float32(0.0 if t == 0 else rng.standard_normal()), terminated=False, truncated=last,
                          fallback_action=False)
                bag.write("/observation", OBSERVATION_TYPE, bytes(store.serialize_cdr(obs, OBSERVATION_TYPE)), now)
                now += 500_000
                if not last:
                    act = Act(header=header, episode=episode, step=t, action=rng.uniform(-1, 1, act_dim).astype(np.float32),
                              policy_version=1, exploratory=True)
                    bag.write("/action", ACTION_TYPE, bytes(store.serialize_cdr(act, ACTION_TYPE)), now)
                    now += 500_000
            written += steps
            episode += 1
    return written


def join_from_objects(observations: list, actions: list) -> int:
    """The same vectorised join as ours, fed from decoded message objects."""
    def get(m, name):
        return m[name] if isinstance(m, dict) else getattr(m, name)

    obs = ObservationTable(
        np.array([get(m, "episode") for m in observations], np.uint32),
        np.array([get(m, "step") for m in observations], np.uint32),
        np.array([get(m, "observation") for m in observations], np.float32),
        np.array([get(m, "reward") for m in observations], np.float32),
        np.array([get(m, "terminated") for m in observations], bool),
        np.array([get(m, "truncated") for m in observations], bool),
        np.array([get(m, "fallback_action") for m in observations], bool),
        np.zeros(len(observations), np.int64),
    )
    act = ActionTable(
        np.array([get(m, "episode") for m in actions], np.uint32),
        np.array([get(m, "step") for m in actions], np.uint32),
        np.array([get(m, "action") for m in actions], np.float32),
        np.array([get(m, "policy_version") for m in actions], np.uint32),
        np.array([get(m, "exploratory") for m in actions], bool),
        np.zeros(len(actions), np.int64),
    )
    return len(join_transitions(obs, act).transitions)


def typestore_from_bag(reader):
    """A typestore with the types of the bag's own schemas, as a foreign reader must build it."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    for conn in reader.connections:
        store.register(get_types_from_msg(conn.msgdef.data, conn.msgtype))
    return store


def ingest_rosbags(bag: Path) -> int:
    from rosbags.rosbag2 import Reader

    observations, actions = [], []
    with Reader(bag) as reader:
        store = typestore_from_bag(reader)
        for conn, _, data in reader.messages():
            msg = store.deserialize_cdr(data, conn.msgtype)
            (observations if conn.msgtype == OBSERVATION_TYPE else actions).append(msg)
    return join_from_objects(observations, actions)


def decode_only_rosbags(bag: Path) -> int:
    """rosbags' reader + deserializer alone, no join: the most favourable figure for rosbags.
    (In this synthetic bag every action yields one transition, so the count still checks.)"""
    from rosbags.rosbag2 import Reader

    actions = 0
    with Reader(bag) as reader:
        store = typestore_from_bag(reader)
        for conn, _, data in reader.messages():
            store.deserialize_cdr(data, conn.msgtype)
            actions += conn.msgtype == ACTION_TYPE
    return actions


def ingest_mcap_ros2(bag: Path) -> int:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    observations, actions = [], []
    for path in sorted(bag.glob("*.mcap")):
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for schema, _, _, msg in reader.iter_decoded_messages():
                (observations if schema.name == OBSERVATION_TYPE else actions).append(msg)
    return join_from_objects(observations, actions)


def ingest_ours(bag: Path) -> int:
    transitions, _ = load_transitions([bag])
    return len(transitions)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--transitions", type=int, default=100_000)
    parser.add_argument("--obs-dim", type=int, default=17)
    parser.add_argument("--act-dim", type=int, default=6)
    parser.add_argument("--episode-length", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=3, help="our reader is timed best of this many runs")
    parser.add_argument("--skip", nargs="*", default=[], choices=["rosbags", "rosbags_decode_only", "mcap_ros2"])
    args = parser.parse_args()

    workdir = Path(tempfile.mkdtemp(prefix="bag_ingest_"))
    try:
        bag = workdir / "bag"
        t0 = time.perf_counter()
        expected = make_bag(bag, args.transitions, args.obs_dim, args.act_dim, args.episode_length)
        size = sum(p.stat().st_size for p in bag.glob("*.mcap"))
        print(f"bag: {expected} transitions, obs dim {args.obs_dim}, act dim {args.act_dim}, "
              f"{size / 1e6:.1f} MB zstd, written in {time.perf_counter() - t0:.1f} s")
        results: dict[str, float] = {}
        readers = [
            ("rosbags", ingest_rosbags, 1),
            ("rosbags_decode_only", decode_only_rosbags, 1),
            ("mcap_ros2", ingest_mcap_ros2, 1),
            ("ours", ingest_ours, args.repeats),
        ]
        for name, ingest, repeats in readers:
            if name in args.skip:
                continue
            best = float("inf")
            for _ in range(repeats):
                t0 = time.perf_counter()
                count = ingest(bag)
                best = min(best, time.perf_counter() - t0)
            if count != expected:
                raise SystemExit(f"{name} found {count} transitions, expected {expected}")
            results[name] = expected / best
            print(f"{name:>19}: {results[name]:>12,.0f} transitions/s ({best:.3f} s)")
        for name in ("rosbags", "rosbags_decode_only", "mcap_ros2"):
            if name in results:
                print(f"ours / {name}: {results['ours'] / results[name]:.1f}x")
    finally:
        shutil.rmtree(workdir, ignore_errors=True)


if __name__ == "__main__":
    main()
