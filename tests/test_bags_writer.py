"""Our bag writer, checked by independent readers: the mcap library (+ mcap_ros2's decoder) and rosbags."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
import yaml

from helpers.bags_support import ACT, MSGS_DIR, OBS, Episode, make_loop, obs_value, write_loop
from ddpg_ros.bags import BagWriter, BagWriterError, QosProfile, load_transitions
from ddpg_ros.bags.offered_qos import qos_list_from_yaml

SEPARATOR = "=" * 80


def _written_counts(loop) -> Counter:
    return Counter(topic for topic, _, _, _ in loop.messages)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    loop = make_loop([Episode(30, "terminated"), Episode(25, "truncated"), Episode(10, "open")], namespace="/robot1")
    path = tmp_path_factory.mktemp("bags") / "run"
    qos = QosProfile(history="keep_all", depth=0, durability="transient_local")
    with BagWriter(path, compression="zstd", chunk_size=2048) as writer:
        writer.add_topic("/robot1/observation", OBS, [qos])
        write_loop(writer, loop)
    return path, loop, qos


def test_mcap_library_reads_our_bag_with_mcap_ros2_decoder(recorded):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path, loop, qos = recorded
    files = sorted(path.glob("*.mcap"))
    assert len(files) == 1
    counts: Counter = Counter()
    with open(files[0], "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        assert header.profile == "ros2"
        summary = reader.get_summary()
        assert summary.statistics.chunk_count > 3  # small chunks: really chunked
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            counts[channel.topic] += 1
            assert channel.message_encoding == "cdr"
            assert schema.encoding == "ros2msg"
            assert schema.name == (OBS if channel.topic.endswith("observation") else ACT)
            if channel.topic.endswith("observation") and counts[channel.topic] == 1:
                assert decoded.episode == 0 and decoded.step == 0
                assert decoded.header.frame_id == "Synthetic-v0"
                np.testing.assert_array_equal(np.asarray(decoded.observation, np.float32), obs_value(0, 0))
        channels = {c.topic: c for c in summary.channels.values()}
    assert counts == _written_counts(loop)
    offered = qos_list_from_yaml(channels["/robot1/observation"].metadata["offered_qos_profiles"])
    assert offered == [qos]
    assert qos_list_from_yaml(channels["/robot1/action"].metadata["offered_qos_profiles"]) == [QosProfile()]


def test_schema_text_has_dependencies_appended_as_rosbag2_writes_them(recorded):
    from mcap.reader import make_reader

    path, _, _ = recorded
    with open(next(path.glob("*.mcap")), "rb") as f:
        schemas = {s.name: s.data.decode() for s in make_reader(f).get_summary().schemas.values()}
    text = schemas[OBS]
    own = (MSGS_DIR / "Observation.msg").read_text()
    assert text.startswith(own)
    assert f"\n{SEPARATOR}\nMSG: std_msgs/Header\n" in text
    assert f"\n{SEPARATOR}\nMSG: builtin_interfaces/Time\n" in text
    assert text.index("MSG: std_msgs/Header") < text.index("MSG: builtin_interfaces/Time")
    assert "int32 sec" in text and "string frame_id" in text
    assert text.count(SEPARATOR) == 2


def test_rosbags_reads_our_bag_directory(recorded):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    path, loop, qos = recorded
    store = get_typestore(Stores.ROS2_JAZZY)
    counts: Counter = Counter()
    with Reader(path) as reader:
        assert reader.message_count == len(loop.messages)
        for conn in reader.connections:
            store.register(get_types_from_msg(conn.msgdef.data, conn.msgtype))
        by_topic = {c.topic: c for c in reader.connections}
        assert by_topic["/robot1/observation"].msgcount == _written_counts(loop)["/robot1/observation"]
        assert by_topic["/robot1/observation"].ext.offered_qos_profiles[0].depth == qos.depth
        assert by_topic["/robot1/observation"].ext.offered_qos_profiles[0].durability.name == "TRANSIENT_LOCAL"
        last_step = {}
        for conn, _, data in reader.messages():
            msg = store.deserialize_cdr(data, conn.msgtype)
            counts[conn.topic] += 1
            last_step[conn.topic] = (msg.episode, msg.step)
    assert counts == _written_counts(loop)
    assert last_step["/robot1/observation"] == (2, 10)


def test_metadata_yaml_is_rosbag2_version_9(recorded):
    path, loop, qos = recorded
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9
    assert info["storage_identifier"] == "mcap"
    assert info["message_count"] == len(loop.messages)
    assert info["relative_file_paths"] == ["run_0.mcap"]
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert topics["/robot1/action"]["message_count"] == _written_counts(loop)["/robot1/action"]
    assert topics["/robot1/observation"]["topic_metadata"]["offered_qos_profiles"][0]["history"] == "keep_all"
    assert topics["/robot1/observation"]["topic_metadata"]["serialization_format"] == "cdr"


@pytest.mark.parametrize("split", ["size", "duration"])
def test_split_produces_several_files_all_listed(tmp_path, split):
    from rosbags.rosbag2 import Reader

    loop = make_loop([Episode(150, "truncated")] * 4, period_ns=10_000_000)  # 6 s of messages
    path = tmp_path / "split"
    options = {"max_file_size": 20_000} if split == "size" else {"max_file_duration_s": 1.0}
    with BagWriter(path, chunk_size=4096, **options) as writer:
        write_loop(writer, loop)
    files = sorted(p.name for p in path.glob("*.mcap"))
    assert len(files) >= 3
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert sorted(info["relative_file_paths"]) == files
    assert sorted(f["path"] for f in info["files"]) == files
    assert sum(f["message_count"] for f in info["files"]) == len(loop.messages)
    if split == "duration":
        assert all(f["duration"]["nanoseconds"] < 1_000_000_000 for f in info["files"])
    with Reader(path) as reader:
        assert sum(1 for _ in reader.messages()) == len(loop.messages)
    transitions, stats = load_transitions([path])
    assert len(transitions) == len(loop.expected)  # episodes joined across file boundaries
    assert stats.join.dropped_observations == 0 and len(stats.files_read) == len(files)


def test_lz4_chunks_are_readable_by_the_mcap_library(tmp_path):
    from mcap.reader import make_reader

    loop = make_loop([Episode(40, "terminated")])
    path = tmp_path / "lz4bag"
    with BagWriter(path, compression="lz4", chunk_size=1024) as writer:
        write_loop(writer, loop)
    with open(next(path.glob("*.mcap")), "rb") as f:
        reader = make_reader(f)
        assert {c.compression for c in reader.get_summary().chunk_indexes} == {"lz4"}
        assert sum(1 for _ in reader.iter_messages()) == len(loop.messages)
    transitions, _ = load_transitions([path])
    assert len(transitions) == len(loop.expected)


def test_writer_refuses_to_overwrite_and_type_changes(tmp_path):
    path = tmp_path / "once"
    with BagWriter(path) as writer:
        writer.add_topic("/observation", OBS)
        with pytest.raises(BagWriterError):
            writer.add_topic("/observation", ACT)
    with pytest.raises(BagWriterError):
        BagWriter(path)
