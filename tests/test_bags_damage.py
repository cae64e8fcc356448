"""Bad bags: truncated, corrupt, garbage, foreign, stale metadata, and a writer killed with SIGKILL.

Each is skipped with a clear message in the stats (not logged: the caller shows them) and the valid
data around it kept.
"""

from __future__ import annotations

import logging
import os
import signal
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path


from helpers.bags_support import Episode, make_loop, write_loop
from ddpg_ros.bags import BagWriter, load_transitions

REPO = Path(__file__).resolve().parents[1]


def _count_messages_in_whole_chunks(path: Path) -> tuple[int, int]:
    """(messages, chunks) in the complete chunks of a possibly cut-off file, read by the mcap library."""
    from mcap.records import Chunk, Message
    from mcap.stream_reader import StreamReader, breakup_chunk

    messages = chunks = 0
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, emit_chunks=True).records:
                if isinstance(record, Chunk):
                    chunks += 1
                    messages += sum(isinstance(r, Message) for r in breakup_chunk(record))
                elif isinstance(record, Message):
                    messages += 1
        except Exception:  # the cut-off end: everything before it has been counted
            pass
    return messages, chunks


def _bag(tmp_path: Path, name: str, episodes, **options) -> tuple[Path, object]:
    loop = make_loop(episodes)
    path = tmp_path / name
    with BagWriter(path, chunk_size=2048, **options) as writer:
        write_loop(writer, loop)
    return path, loop


def test_truncated_file_keeps_the_chunks_before_the_cut(tmp_path, caplog):
    path, loop = _bag(tmp_path, "cut", [Episode(200, "truncated")])
    mcap = next(path.glob("*.mcap"))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) * 2 // 3])
    expected_messages, chunks = _count_messages_in_whole_chunks(mcap)
    assert chunks >= 3
    with caplog.at_level(logging.DEBUG):
        transitions, stats = load_transitions([path])
    assert stats.observations + stats.actions == expected_messages
    assert 0 < len(transitions) < len(loop.expected)
    assert any("truncated at byte" in p and "data before it is kept" in p for p in stats.problems)
    assert not caplog.records  # reported once, in the stats: the caller decides how to show it


def test_corrupt_chunk_is_skipped_and_the_others_kept(tmp_path):
    path, loop = _bag(tmp_path, "flip", [Episode(200, "truncated")])
    mcap = next(path.glob("*.mcap"))
    data = bytearray(mcap.read_bytes())
    total_messages, chunks = _count_messages_in_whole_chunks(mcap)
    # Walk the top-level records to the second chunk (opcode 6) and garble its compressed bytes.
    offsets = []
    pos = 8
    while pos < len(data):
        op, length = data[pos], int.from_bytes(data[pos + 1:pos + 9], "little")
        if op == 6:
            offsets.append(pos)
        if op == 0x0F:
            break
        pos += 9 + length
    target = offsets[1]
    for i in range(target + 80, target + 120):
        data[i] ^= 0x5A
    mcap.write_bytes(bytes(data))
    transitions, stats = load_transitions([path])
    assert stats.chunks_skipped == 1 and stats.chunks_read == chunks - 1
    assert any(f"chunk at byte {target}" in p and "chunk skipped" in p for p in stats.problems)
    assert 0 < stats.observations + stats.actions < total_messages
    assert len(transitions) > len(loop.expected) // 2
    assert stats.join.dropped_observations > 0  # the lost chunk shows up as a gap, not as bad data


def test_garbage_and_empty_files_beside_a_good_bag(tmp_path, caplog):
    path, loop = _bag(tmp_path, "mixed", [Episode(50, "terminated")])
    (path / "zz_garbage.mcap").write_bytes(os.urandom(5000))
    (path / "zz_empty.mcap").write_bytes(b"")
    (path / "zz_magic_only.mcap").write_bytes(b"\x89MCAP0\r\n\x01\xff\xff")
    with caplog.at_level(logging.DEBUG):
        transitions, stats = load_transitions([path, tmp_path / "does_not_exist"])
    assert len(transitions) == len(loop.expected)
    skipped = stats.files_skipped
    assert "not an MCAP file (bad magic)" in skipped[str(path / "zz_garbage.mcap")]
    assert "empty" in skipped[str(path / "zz_empty.mcap")]
    assert any("zz_magic_only.mcap: truncated" in p for p in stats.problems)
    assert any("does_not_exist: no such file" in p for p in stats.problems)
    assert not caplog.records


def test_foreign_bag_is_skipped_and_named(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    String = store.types["std_msgs/msg/String"]
    foreign = tmp_path / "foreign"
    with Writer(foreign, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
        for i in range(20):
            writer.write(conn, i, bytes(store.serialize_cdr(String(data=f"hello {i}"), "std_msgs/msg/String")))
    good, loop = _bag(tmp_path, "good", [Episode(30, "truncated")])
    transitions, stats = load_transitions([foreign, good])
    assert len(transitions) == len(loop.expected)
    (reason,) = [r for p, r in stats.files_skipped.items() if p.startswith(str(foreign))]
    assert "no ddpg_ros_msgs Observation/Action topics" in reason and "/chatter" in reason
    assert stats.ignored_topics == {"/chatter (std_msgs/msg/String)": 20}


def test_missing_and_stale_metadata(tmp_path):
    path, loop = _bag(tmp_path, "meta", [Episode(120, "truncated")] * 3, max_file_size=8000)
    files = sorted(path.glob("*.mcap"))
    assert len(files) >= 3
    (path / "metadata.yaml").write_text(
        (path / "metadata.yaml").read_text().replace(f"- {files[-1].name}\n", "", 1)
    )  # stale: the last file not listed
    transitions, stats = load_transitions([path])
    assert len(transitions) == len(loop.expected)
    (path / "metadata.yaml").unlink()
    transitions, stats = load_transitions([path])
    assert len(transitions) == len(loop.expected)
    assert any("metadata.yaml: missing" in p for p in stats.problems)
    (path / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed")
    transitions, stats = load_transitions([path])
    assert len(transitions) == len(loop.expected)
    assert any("metadata.yaml: unreadable" in p for p in stats.problems)


_KILLED_WRITER = textwrap.dedent(
    """
    import sys, time
    sys.path[:0] = [{repo!r}, {tests!r}]
    from helpers.bags_support import Episode, make_loop
    from ddpg_ros.bags import BagWriter

    loop = make_loop([Episode(400, "truncated")] * 50)
    writer = BagWriter({bag!r}, chunk_size=4096, chunk_interval_s=0.05, max_file_size=60_000)
    for i, (topic, type_name, data, stamp) in enumerate(loop.messages):
        writer.write(topic, type_name, data, stamp)
        if i == 3000:
            print("running", flush=True)
        if i % 50 == 0:
            time.sleep(0.001)
    print("finished without being killed", flush=True)
    """
)


def test_sigkilled_writer_leaves_a_readable_bag(tmp_path, ros):
    bag = tmp_path / "killed"
    script = _KILLED_WRITER.format(repo=str(REPO), tests=str(REPO / "tests"), bag=str(bag))
    proc = ros.process([sys.executable, "-c", script], None, stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "running"
    time.sleep(0.3)
    os.kill(proc.pid, signal.SIGKILL)
    assert proc.wait(timeout=10) == -signal.SIGKILL
    files = sorted(bag.glob("*.mcap"))
    assert len(files) >= 2  # it had split, and was killed while writing a later file
    expected = 0
    chunks = 0
    for f in files:
        m, c = _count_messages_in_whole_chunks(f)
        expected += m
        chunks += c
    transitions, stats = load_transitions([bag])
    # Every message of every finished chunk, and the closed files, are read.
    assert stats.observations + stats.actions == expected
    assert stats.chunks_read == chunks
    assert len(transitions) > 1000
    assert stats.malformed_messages == 0 and stats.join.duplicate_observations == 0
    # The independent reader agrees on the files that were closed before the kill.
    from mcap.reader import make_reader

    with open(files[0], "rb") as f:
        assert sum(1 for _ in make_reader(f).iter_messages()) == _count_messages_in_whole_chunks(files[0])[0]


def test_a_message_index_pointing_beyond_2_63_falls_back_to_walking_the_chunk(tmp_path):
    # A MessageIndex (opcode 7: channel id u16, records length u32, then (time u64, offset u64)
    # pairs) whose first offset has its top bit set: as int64 it would be negative and pass a
    # naive bounds check. The chunk itself is intact, so nothing may be lost.
    path, loop = _bag(tmp_path, "index", [Episode(100, "truncated")])
    mcap = next(path.glob("*.mcap"))
    expected, _ = load_transitions([path])
    data = bytearray(mcap.read_bytes())
    pos, patched = 8, False
    while pos < len(data) and not patched:
        op, length = data[pos], int.from_bytes(data[pos + 1:pos + 9], "little")
        if op == 0x07 and int.from_bytes(data[pos + 11:pos + 15], "little") >= 16:
            first_offset = pos + 9 + 6 + 8
            data[first_offset:first_offset + 8] = (2**63 + 5).to_bytes(8, "little")
            patched = True
        pos += 9 + length
    assert patched
    mcap.write_bytes(bytes(data))
    transitions, stats = load_transitions([path])
    assert len(transitions) == len(expected) == len(loop.expected)
    assert stats.chunks_skipped == 0


def test_a_sqlite3_bag_is_named_once_with_what_to_do(tmp_path):
    # What `ros2 bag record` writes with its sqlite3 storage: metadata.yaml naming a .db3 file.
    bag = tmp_path / "sqlite_bag"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: sqlite3\n"
                                       "  relative_file_paths: [sqlite_bag_0.db3]\n")
    (bag / "sqlite_bag_0.db3").write_bytes(b"SQLite format 3\x00" + os.urandom(4000))
    transitions, stats = load_transitions([bag])
    assert len(transitions) == 0
    assert len(stats.problems) == 1, stats.problems
    assert "sqlite_bag_0.db3" in stats.problems[0] and "ros2 bag convert" in stats.problems[0]


GIB = 1 << 30


def _zeros_compressed(compression: str, size: int) -> bytes:
    """A frame of `size` zero bytes, compressed as it streams (never `size` bytes in memory): zstd
    gives 32 kB for 1 GiB, with the size in its frame header; lz4 4.4 MB."""
    zeros = bytes(1 << 20)
    if compression == "zstd":
        import zstandard

        compressor = zstandard.ZstdCompressor(level=1).compressobj(size=size)
        return b"".join([compressor.compress(zeros) for _ in range(size >> 20)] + [compressor.flush()])
    import lz4.frame

    compressor = lz4.frame.LZ4FrameCompressor()
    return b"".join([compressor.begin()] + [compressor.compress(zeros) for _ in range(size >> 20)] + [compressor.flush()])


def _chunk_record(compression: str, data: bytes, claimed: int) -> bytes:
    """An MCAP Chunk record (opcode 6) of `data` that says its records are `claimed` bytes."""
    name = compression.encode()
    content = (struct.pack("<QQQI", 0, 0, claimed, 0) + struct.pack("<I", len(name)) + name
               + struct.pack("<Q", len(data)) + data)
    return bytes([6]) + struct.pack("<Q", len(content)) + content


def _chunks(data: bytes) -> list[tuple[int, int]]:
    """(offset, end) of each top-level Chunk record of an MCAP file's bytes."""
    found, pos = [], 8
    while pos + 9 <= len(data) and data[pos] != 0x0F:
        end = pos + 9 + int.from_bytes(data[pos + 1:pos + 9], "little")
        if data[pos] == 6:
            found.append((pos, end))
        pos = end
    return found


_READ_AND_MEASURE = textwrap.dedent(
    """
    import json, resource, sys
    sys.path[:0] = [{repo!r}]
    from ddpg_ros.bags import load_transitions

    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    transitions, stats = load_transitions([{bag!r}])
    grew = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before
    print(json.dumps({{"messages": stats.observations + stats.actions, "transitions": len(transitions),
                      "skipped": stats.chunks_skipped, "problems": stats.problems, "grew_mib": grew / 1024}}))
    """
)


def test_chunks_that_decompress_to_gigabytes_are_refused_without_the_memory(tmp_path):
    import json

    from mcap.records import Chunk, Message
    from mcap.stream_reader import StreamReader, breakup_chunk

    path, _ = _bag(tmp_path, "bombs", [Episode(200, "truncated")])
    mcap = next(path.glob("*.mcap"))
    data = mcap.read_bytes()
    with open(mcap, "rb") as f:
        per_chunk = [sum(isinstance(m, Message) for m in breakup_chunk(r))
                     for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    bombs = {1: _chunk_record("zstd", _zeros_compressed("zstd", GIB), 4096),  # its frame says 1 GiB
             2: _chunk_record("lz4", _zeros_compressed("lz4", GIB), 4096),
             3: _chunk_record("zstd", _zeros_compressed("zstd", 1 << 20), GIB)}  # claims 1 GiB itself
    spans = _chunks(data)
    crafted, pos = [], 0
    for index, (start, end) in enumerate(spans):
        if index in bombs:
            crafted += [data[pos:start], bombs[index]]
            pos = end
    mcap.write_bytes(b"".join(crafted + [data[pos:]]))
    assert mcap.stat().st_size < 6 << 20  # a small file holding 3 GiB of zeros
    script = _READ_AND_MEASURE.format(repo=str(REPO), bag=str(path))
    read = json.loads(subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True,
                                     timeout=120).stdout)
    assert read["grew_mib"] < 100, read  # not the GiB any of them decompresses to
    assert read["skipped"] == 3 and read["messages"] == sum(per_chunk) - sum(per_chunk[i] for i in bombs)
    starts = [start for start, _ in _chunks(mcap.read_bytes())]
    problems = [p for p in read["problems"] if "chunk at byte" in p]
    assert problems == [
        f"{mcap}: chunk at byte {starts[1]}: unreadable (ChunkSizeError: decompresses to more than the 4096 bytes it "
        "claims); chunk skipped, the rest kept",
        f"{mcap}: chunk at byte {starts[2]}: unreadable (ChunkSizeError: decompresses to more than the 4096 bytes it "
        "claims); chunk skipped, the rest kept",
        f"{mcap}: chunk at byte {starts[3]}: unreadable (ChunkSizeError: claims {GIB} bytes decompressed, more than the "
        "268435456 read); chunk skipped, the rest kept"], read["problems"]
    assert read["transitions"] > 100
