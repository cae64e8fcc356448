"""A rosbag2-conformant bag writer for already-serialized CDR messages (no rclpy).

A bag is a directory `NAME/` holding `NAME_0.mcap`, `NAME_1.mcap`, ... (the MCAP `ros2`
profile: message encoding `cdr`, schema encoding `ros2msg`, chunked, zstd or lz4) and a
`metadata.yaml` as rosbag2 writes it. The hot path is `write()`: it hands the bytes to the
mcap library's chunk builder and nothing else; no decoding.

Crash safety: every byte the mcap library emits goes straight to the file descriptor (no
user-space buffer), so once a chunk and its message indexes are written, a SIGKILL cannot
take them back. A chunk is closed when it reaches `chunk_size` or, so that a crash loses at
most about a second of data, when `chunk_interval_s` has passed since the last one.
metadata.yaml is rewritten at every split and at close; a killed writer leaves it stale or
missing, and our reader scans the .mcap files anyway.
"""

from __future__ import annotations

import contextlib
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType

from mcap.data_stream import RecordBuilder
from mcap.records import Channel, Schema
from mcap.writer import CompressionType, Writer as McapWriter

from .. import __version__
from ..atomic import atomic_write_text
from .metadata import METADATA_FILE, FileInfo, TopicInfo, render_metadata, type_description_hash
from .msgdef import full_definition_text, normalize_type_name
from .offered_qos import QosProfile, qos_list_to_yaml

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE, "": CompressionType.NONE}
# A message record's framing around its data: opcode, length, channel, sequence, two times.
_MESSAGE_RECORD_OVERHEAD = 1 + 8 + 2 + 4 + 8 + 8


class BagWriterError(RuntimeError):
    pass


class _UnbufferedFile:
    """A write-only file whose writes reach the kernel at once (so survive a SIGKILL of this process).

    The mcap library writes whole records (a chunk, its indexes) per call, so going without a
    user-space buffer costs a handful of system calls per chunk.
    """

    def __init__(self, path: Path):
        # 0666 less the umask, as open() makes a file (0644 took group write away under umask 002).
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        self._position = 0

    def write(self, data: bytes | bytearray | memoryview) -> int:
        view = memoryview(data)
        while view:
            written = os.write(self._fd, view)
            view = view[written:]
        self._position += len(data)
        return len(data)

    def tell(self) -> int:
        return self._position

    def flush(self) -> None:
        pass

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


@dataclass
class _Topic:
    info: TopicInfo
    schema_text: str


@dataclass
class _OpenFile:
    index: int
    path: Path
    stream: _UnbufferedFile
    mcap: McapWriter
    channel_ids: dict[str, int] = field(default_factory=dict)
    schema_ids: dict[str, int] = field(default_factory=dict)
    message_count: int = 0
    first_ns: int | None = None
    last_ns: int = 0
    pending_chunk_bytes: int = 0  # estimate of what sits in the unfinished chunk (uncompressed)
    last_chunk_time: float = field(default_factory=time.monotonic)

    def info(self) -> FileInfo:
        start = self.first_ns or 0
        return FileInfo(self.path.name, start, max(0, self.last_ns - start), self.message_count)


class BagWriter:
    """Writes serialized messages into a rosbag2 bag directory.

    compression: 'zstd' (rosbag2's default), 'lz4' or 'none', per chunk.
    max_file_size: split into a new .mcap once the current one reaches this many bytes (0: never).
    max_file_duration_s: split once a file spans this much message time (0: never).
    chunk_interval_s: close the chunk in progress after this much wall time (None: only by size).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        compression: str = "zstd",
        chunk_size: int = 1 << 20,
        max_file_size: int = 0,
        max_file_duration_s: float = 0.0,
        chunk_interval_s: float | None = 1.0,
        custom_data: dict[str, str] | None = None,
    ):
        if compression not in _COMPRESSION:
            raise BagWriterError(f"compression must be one of zstd, lz4, none; got {compression!r}")
        self.path = Path(path)
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise BagWriterError(f"{self.path} exists and is not an empty directory; not overwriting")
        self.path.mkdir(parents=True, exist_ok=True)
        self.compression = "" if compression == "none" else compression
        self._compression_type = _COMPRESSION[compression]
        self.chunk_size = chunk_size
        self.max_file_size = max_file_size
        self.max_file_duration_ns = int(max_file_duration_s * 1e9)
        self.chunk_interval_s = chunk_interval_s
        self.custom_data = custom_data
        self._topics: dict[str, _Topic] = {}
        self._closed_files: list[FileInfo] = []
        self._file: _OpenFile | None = None
        self._next_index = 0
        self._closed = False

    # -- topics -----------------------------------------------------------------------------

    def add_topic(
        self,
        topic: str,
        type_name: str,
        offered_qos_profiles: list[QosProfile] | None = None,
        definition_text: str | None = None,
        type_hash: str | None = None,
    ) -> None:
        """Declares a topic; its schema is the rosbag2 complete .msg definition unless given."""
        type_name = normalize_type_name(type_name)
        existing = self._topics.get(topic)
        if existing is not None:
            if existing.info.type_name != type_name:
                raise BagWriterError(f"topic {topic} already recorded as {existing.info.type_name}, not {type_name}")
            return
        text = definition_text if definition_text is not None else full_definition_text(type_name)
        info = TopicInfo(
            topic,
            type_name,
            list(offered_qos_profiles) if offered_qos_profiles else [QosProfile()],
            type_hash if type_hash is not None else type_description_hash(type_name),
        )
        self._topics[topic] = _Topic(info, text)
        if self._file is not None:
            self._register(self._file, self._topics[topic])

    @property
    def topics(self) -> list[TopicInfo]:
        return [t.info for t in self._topics.values()]

    @property
    def files(self) -> list[Path]:
        names = [f.path for f in self._closed_files] + ([self._file.path.name] if self._file else [])
        return [self.path / name for name in names]

    # -- writing ----------------------------------------------------------------------------

    def write(self, topic: str, type_name: str, data: bytes | memoryview, timestamp_ns: int,
              sent_ns: int | None = None) -> None:
        """Appends one serialized (CDR) message received at `timestamp_ns` (MCAP log_time), sent by its
        publisher at `sent_ns` (publish_time, rosbag2's send_timestamp; the receive time where None)."""
        if self._closed:
            raise BagWriterError("bag writer is closed")
        entry = self._topics.get(topic)
        if entry is None:
            self.add_topic(topic, type_name)
            entry = self._topics[topic]
        file = self._file
        if file is None or self._should_split(file, timestamp_ns):
            file = self._start_next_file()
        stream_before = file.stream.tell()
        file.mcap.add_message(
            channel_id=file.channel_ids[topic], log_time=timestamp_ns, data=data,
            publish_time=timestamp_ns if sent_ns is None else sent_ns,
        )
        entry.info.message_count += 1
        file.message_count += 1
        if file.first_ns is None or timestamp_ns < file.first_ns:
            file.first_ns = timestamp_ns
        file.last_ns = max(file.last_ns, timestamp_ns)
        now = time.monotonic()
        if file.stream.tell() != stream_before:  # the library just wrote a full chunk
            file.pending_chunk_bytes = 0
            file.last_chunk_time = now
        else:
            file.pending_chunk_bytes += len(data) + _MESSAGE_RECORD_OVERHEAD
            if self.chunk_interval_s is not None and now - file.last_chunk_time >= self.chunk_interval_s:
                self.flush()

    def flush(self) -> None:
        """Closes the chunk in progress, so everything written so far survives a crash."""
        if self._file is not None:
            self._file.mcap.flush()
            self._file.pending_chunk_bytes = 0
            self._file.last_chunk_time = time.monotonic()

    def _should_split(self, file: _OpenFile, timestamp_ns: int) -> bool:
        if file.message_count == 0:
            return False
        if self.max_file_size and file.stream.tell() + file.pending_chunk_bytes >= self.max_file_size:
            return True
        return bool(
            self.max_file_duration_ns and file.first_ns is not None
            and timestamp_ns - file.first_ns >= self.max_file_duration_ns
        )

    def _start_next_file(self) -> _OpenFile:
        if self._file is not None:
            self._finish_file(self._file)
        path = self.path / f"{self.path.name}_{self._next_index}.mcap"
        stream = _UnbufferedFile(path)
        mcap = McapWriter(stream, chunk_size=self.chunk_size, compression=self._compression_type)  # type: ignore[arg-type]
        mcap.start(profile="ros2", library=f"ddpg_ros/{__version__} (mcap python writer)")
        self._file = _OpenFile(self._next_index, path, stream, mcap)
        self._next_index += 1
        for entry in self._topics.values():  # each file describes every topic, as rosbag2's do
            self._register(self._file, entry)
        # Announce the new file at once, so readers that trust metadata.yaml see it too.
        self._write_metadata()
        return self._file

    def _register(self, file: _OpenFile, entry: _Topic) -> None:
        """Schema and channel records, written twice: once between chunks, straight to the file, so
        that no corrupt chunk can take a topic's definition with it; and once through the library
        (which puts them in the next chunk and in the summary). MCAP allows identical repeats."""
        info = entry.info
        self.flush()  # the standalone copies must not land inside the chunk being built
        standalone = RecordBuilder()
        schema_id = file.schema_ids.get(info.type_name)
        if schema_id is None:
            data = entry.schema_text.encode()
            schema_id = file.mcap.register_schema(info.type_name, "ros2msg", data)
            file.schema_ids[info.type_name] = schema_id
            Schema(id=schema_id, name=info.type_name, encoding="ros2msg", data=data).write(standalone)
        metadata = {
            "offered_qos_profiles": qos_list_to_yaml(info.offered_qos_profiles),
            "topic_type_hash": info.type_description_hash,
        }
        channel_id = file.mcap.register_channel(
            topic=info.name, message_encoding="cdr", schema_id=schema_id, metadata=metadata
        )
        file.channel_ids[info.name] = channel_id
        Channel(id=channel_id, topic=info.name, message_encoding="cdr", schema_id=schema_id, metadata=metadata).write(standalone)
        file.stream.write(standalone.end())

    def _finish_file(self, file: _OpenFile) -> None:
        file.mcap.add_metadata("rosbag2", {"ROS_DISTRO": "jazzy", "serialized_metadata": self._metadata_text()})
        file.mcap.finish()
        file.stream.close()
        self._closed_files.append(file.info())
        self._file = None

    # -- metadata ---------------------------------------------------------------------------

    def _metadata_text(self) -> str:
        files = list(self._closed_files) + ([self._file.info()] if self._file is not None else [])
        return render_metadata(self.topics, files, custom_data=self.custom_data)

    def _write_metadata(self) -> None:
        # `ros2 bag info` may read it meanwhile, and a crash must leave the old or the new one whole.
        atomic_write_text(self.path / METADATA_FILE, self._metadata_text())

    def close(self) -> None:
        """Finishes the open .mcap (summary, indexes) and writes the final metadata.yaml."""
        if self._closed:
            return
        self._closed = True
        if self._file is not None:
            self._finish_file(self._file)
        self._write_metadata()

    def remove(self) -> None:
        """Closes the bag and removes what it wrote (its .mcap files, metadata.yaml) and its
        folder, which it found empty or made: a bag without a message only stands in the way of
        the next recording under its name (a failed fleet launch's refused the rerun's recorder)."""
        self.close()
        for path in [*self.files, self.path / METADATA_FILE]:
            path.unlink(missing_ok=True)
        with contextlib.suppress(OSError):  # what someone else put there meanwhile stays, and the folder
            self.path.rmdir()

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()
