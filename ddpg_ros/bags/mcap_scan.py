"""A forgiving, incremental MCAP reader that locates messages in bulk.

Why our own and not the mcap library's reader: (1) a bag from a killed recorder has no
summary and may end in half a record; we want every complete chunk before the damage,
and a corrupt chunk should cost only itself; (2) a live file grows, and a watcher wants to
resume where it stopped; (3) speed: the library yields one Python object per message, while
we hand whole decompressed chunks on as numpy buffers with the positions of the messages,
taken from the chunk's MessageIndex records with vectorised arithmetic (a record-by-record
walk is the fallback when the indexes are missing, e.g. after a crash, or disagree).

Only the data section is read front to back, one record at a time at its offset (the file is
never held whole); the summary section, attachments and metadata records are not read. A
chunk's records are decompressed no larger than ddpg_ros.bags.decompress allows, whatever the
file claims, and a record larger than a chunk may be is skipped with its problem.
"""

from __future__ import annotations

import os
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .decompress import MAX_CHUNK_BYTES, decompress_chunk
from .gather import gather

MAGIC = b"\x89MCAP0\r\n"

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_MESSAGE_INDEX = 1, 2, 3, 4, 5, 6, 7
OP_DATA_END = 0x0F
# Message record: opcode u8, length u64, channel_id u16, sequence u32, log_time u64, publish_time u64, data.
MESSAGE_HEADER_SIZE = 2 + 4 + 8 + 8
RECORD_PREFIX = 9

_RECORD_PREFIX = struct.Struct("<BQ")
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_CHUNK_FIXED = struct.Struct("<QQQI")
# A record's content is read only for these; a chunk's holds its fixed fields and compression name
# besides its records, and a compressor may add to incompressible data: 64 KiB above the chunk cap.
_READ_OPS = (OP_HEADER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_MESSAGE_INDEX)
MAX_RECORD_BYTES = MAX_CHUNK_BYTES + (1 << 16)


class McapFormatError(ValueError):
    pass


@dataclass(frozen=True)
class Schema:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class Channel:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]


@dataclass
class MessageBlock:
    """Messages found in one buffer: where each one's data starts and ends, and its channel."""

    buffer: np.ndarray  # uint8
    channel_id: np.ndarray  # uint16 (n,)
    log_time: np.ndarray  # uint64 (n,)
    publish_time: np.ndarray  # uint64 (n,)
    data_start: np.ndarray  # int64 (n,)
    data_length: np.ndarray  # int64 (n,)

    def __len__(self) -> int:
        return len(self.channel_id)


@dataclass
class ScanResult:
    blocks: list[MessageBlock] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    chunks_read: int = 0
    chunks_skipped: int = 0
    block_bytes: int = 0  # the blocks' buffers, together
    more: bool = False  # stopped at max_bytes: the next scan goes on from there


class _Cursor:
    """Reads MCAP primitives (strings, maps) out of one record's content."""

    def __init__(self, data: bytes | memoryview, pos: int = 0):
        self.data = data
        self.pos = pos

    def u16(self) -> int:
        (v,) = _U16.unpack_from(self.data, self.pos)
        self.pos += 2
        return v

    def u32(self) -> int:
        (v,) = _U32.unpack_from(self.data, self.pos)
        self.pos += 4
        return v

    def u64(self) -> int:
        (v,) = _U64.unpack_from(self.data, self.pos)
        self.pos += 8
        return v

    def raw(self, n: int) -> bytes:
        if self.pos + n > len(self.data):
            raise McapFormatError("field runs past its record")
        out = bytes(self.data[self.pos:self.pos + n])
        self.pos += n
        return out

    def string(self) -> str:
        return self.raw(self.u32()).decode("utf-8", errors="replace")

    def string_map(self) -> dict[str, str]:
        end = self.pos + 4 + self.u32()
        out = {}
        while self.pos < end:
            key = self.string()
            out[key] = self.string()
        return out


def _parse_schema(content: bytes) -> Schema:
    c = _Cursor(content)
    schema_id = c.u16()
    name = c.string()
    encoding = c.string()
    return Schema(schema_id, name, encoding, c.raw(c.u32()))


def _parse_channel(content: bytes) -> Channel:
    c = _Cursor(content)
    channel_id = c.u16()
    schema_id = c.u16()
    topic = c.string()
    encoding = c.string()
    return Channel(channel_id, schema_id, topic, encoding, c.string_map())


def _walk_records(buf: bytes | memoryview, start: int, end: int) -> tuple[list[int], list[tuple[int, int, int]], int]:
    """Record-by-record walk of buf[start:end]: (message record offsets, (opcode, offset, length) of
    the others, offset where the walk stopped: `end` unless a record runs past it)."""
    messages: list[int] = []
    others: list[tuple[int, int, int]] = []
    unpack = _RECORD_PREFIX.unpack_from
    pos = start
    while pos + RECORD_PREFIX <= end:
        op, length = unpack(buf, pos)
        nxt = pos + RECORD_PREFIX + length
        if nxt > end:
            break
        if op == OP_MESSAGE:
            messages.append(pos)
        else:
            others.append((op, pos, length))
        pos = nxt
    return messages, others, pos


def _offsets_from_indexes(buf: np.ndarray, indexes: list[bytes]) -> np.ndarray | None:
    """Message record offsets listed by a chunk's MessageIndex records, or None if unusable."""
    parts = []
    for content in indexes:
        if len(content) < 6:
            return None
        (records_len,) = _U32.unpack_from(content, 2)
        if records_len % 16 or 6 + records_len > len(content):
            return None
        parts.append(np.frombuffer(content, dtype="<u8", count=records_len // 8, offset=6)[1::2])
    if not parts:
        return None
    offsets = np.sort(np.concatenate(parts))
    # Bound-check while unsigned: a corrupt offset of 2**63 or more turns negative as int64.
    last_start = len(buf) - RECORD_PREFIX - MESSAGE_HEADER_SIZE
    if len(offsets) == 0 or last_start < 0 or int(offsets[-1]) > last_start:
        return None
    offsets = offsets.astype(np.int64)
    if np.any(buf[offsets] != OP_MESSAGE):
        return None
    return offsets


def _locate_messages(buf_bytes: bytes, indexes: list[bytes]) -> tuple[np.ndarray, list[tuple[int, int, int]], int]:
    """(message offsets, other records, end of the last whole record) in a decompressed chunk."""
    buf = np.frombuffer(buf_bytes, dtype=np.uint8)
    offsets = _offsets_from_indexes(buf, indexes) if indexes else None
    if offsets is not None:
        lengths = gather(buf, offsets + 1, np.dtype("<u8"))
        fits = bool(np.all(lengths >= MESSAGE_HEADER_SIZE) and np.all(lengths <= len(buf)))  # before int64
        ends = offsets + RECORD_PREFIX + lengths.astype(np.int64)
        if fits and ends[-1] <= len(buf) and np.all(ends[:-1] <= offsets[1:]):
            # Bytes the index does not cover hold the chunk's other records (schemas,
            # channels); walk just those gaps, and trust the index only if they hold no message.
            gap_starts = np.concatenate(([0], ends))
            gap_ends = np.concatenate((offsets, [len(buf)]))
            others: list[tuple[int, int, int]] = []
            consistent = True
            for gs, ge in zip(gap_starts[gap_starts < gap_ends].tolist(), gap_ends[gap_starts < gap_ends].tolist()):
                found, gap_others, stop = _walk_records(buf_bytes, gs, ge)
                if found or stop != ge:
                    consistent = False
                    break
                others.extend(gap_others)
            if consistent:
                return offsets, others, len(buf)
    found, others, stop = _walk_records(buf_bytes, 0, len(buf_bytes))
    return np.asarray(found, dtype=np.int64), others, stop


def _block_from_offsets(buf_bytes: bytes, offsets: np.ndarray) -> MessageBlock:
    buf = np.frombuffer(buf_bytes, dtype=np.uint8)
    lengths = gather(buf, offsets + 1, np.dtype("<u8")).astype(np.int64)
    return MessageBlock(
        buffer=buf,
        channel_id=gather(buf, offsets + RECORD_PREFIX, np.dtype("<u2")),
        log_time=gather(buf, offsets + RECORD_PREFIX + 6, np.dtype("<u8")),
        publish_time=gather(buf, offsets + RECORD_PREFIX + 14, np.dtype("<u8")),
        data_start=offsets + RECORD_PREFIX + MESSAGE_HEADER_SIZE,
        data_length=lengths - MESSAGE_HEADER_SIZE,
    )


class McapScanner:
    """Reads one .mcap file front to back, resumably: each `scan()` returns what is new since the last.

    `live=True` is for a file still being written: a record cut off at the end is left for the
    next scan instead of being reported as truncation. `max_bytes` bounds what one scan holds:
    it stops once its blocks reach that many bytes (`ScanResult.more`), and the next scan goes on.
    Records are read one at a time at their offsets, so the file is never held whole.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.offset = 0  # where the next scan resumes: the end of the last whole record read
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.profile: str | None = None
        self.finished = False  # DataEnd or Footer seen: nothing more will come
        self.broken = False  # unreadable from here on (bad magic, corrupt framing)

    def scan(self, live: bool = False, max_bytes: int | None = None) -> ScanResult:
        result = ScanResult()
        if self.finished or self.broken:
            return result
        try:
            with open(self.path, "rb") as f:
                size = os.fstat(f.fileno()).st_size  # a live file grows: what is there now
                if self.offset == 0 and not self._skip_magic(f, size, live, result):
                    return result
                self.offset = self._read_records(_Records(f, size, self.path), live, max_bytes, result)
        except OSError as exc:
            self.broken = True
            result.problems.append(f"{self.path}: cannot read ({exc.strerror}); skipped")
            return result
        if not (live or self.finished or result.more or any("truncated at byte" in p for p in result.problems)):
            # Cut off between two records (a killed writer's last flush): nothing is broken,
            # but the file is unfinished, which a reader of a finished bag is told.
            result.problems.append(f"{self.path}: truncated at byte {self.offset} (no data end or footer: "
                                   f"the writer stopped mid-file); the data before it is kept")
        return self._merge_unchunked(result)

    def _skip_magic(self, f, size: int, live: bool, result: ScanResult) -> bool:
        """Whether the file begins with the MCAP magic (then the first record is next); a file
        not (yet) that long is marked broken unless live."""
        if size < len(MAGIC):
            if not live:
                self.broken = True
                result.problems.append(f"{self.path}: empty or shorter than the MCAP magic; skipped")
            return False
        if f.read(len(MAGIC)) != MAGIC:
            self.broken = True
            result.problems.append(f"{self.path}: not an MCAP file (bad magic); skipped")
            return False
        self.offset = len(MAGIC)
        return True

    def _read_records(self, records: _Records, live: bool, max_bytes: int | None, result: ScanResult) -> int:
        """Reads the whole records from `self.offset` on; returns where the first record not read starts."""
        pos = self.offset
        # A chunk is decoded once the MessageIndex records that follow it have been collected.
        pending_chunk: tuple[int, bytes] | None = None
        pending_indexes: list[bytes] = []
        while not self.finished:
            header = records.header(pos, live, result)
            if header is None:
                break
            op, end = header
            if op != OP_MESSAGE_INDEX and pending_chunk is not None:
                self._emit_chunk(pending_chunk, pending_indexes, result)
                pending_chunk, pending_indexes = None, []
            if max_bytes is not None and result.block_bytes >= max_bytes:
                result.more = True  # this record is the next scan's first
                break
            content = records.content(op, pos, end, result)
            try:
                if op == OP_CHUNK and content is not None:
                    pending_chunk = (pos, content)
                elif op == OP_MESSAGE_INDEX and pending_chunk is not None and content is not None:
                    pending_indexes.append(content)
                elif content is not None or op in (OP_DATA_END, OP_FOOTER):
                    self._take_record(op, content, result)
            except (McapFormatError, struct.error) as exc:
                result.problems.append(f"{self.path}: bad record (opcode {op}) at byte {pos}: {exc}; skipped it")
            pos = end
        if pending_chunk is not None:
            self._emit_chunk(pending_chunk, pending_indexes, result)
        return pos

    def _take_record(self, op: int, content: bytes | None, result: ScanResult) -> None:
        """A top-level record other than a chunk and its indexes."""
        if op == OP_MESSAGE:
            # An unchunked file: wrap the single record as a tiny block of its own.
            record = _RECORD_PREFIX.pack(op, len(content)) + content
            result.blocks.append(_block_from_offsets(record, np.zeros(1, dtype=np.int64)))
            result.block_bytes += len(record)
        elif op == OP_HEADER:
            self.profile = _Cursor(content).string()
        elif op in (OP_SCHEMA, OP_CHANNEL):
            self._learn_definition(op, content)
        elif op in (OP_DATA_END, OP_FOOTER):
            self.finished = True

    def _learn_definition(self, op: int, body: bytes) -> None:
        """Keeps a Schema or Channel record (other opcodes carry nothing we use)."""
        if op == OP_SCHEMA:
            schema = _parse_schema(body)
            self.schemas[schema.id] = schema
        elif op == OP_CHANNEL:
            channel = _parse_channel(body)
            self.channels[channel.id] = channel

    def _emit_chunk(self, chunk: tuple[int, bytes], indexes: list[bytes], result: ScanResult) -> None:
        file_offset, content = chunk
        where = f"{self.path}: chunk at byte {file_offset}"
        try:
            _start, _end, size, crc = _CHUNK_FIXED.unpack_from(content, 0)
            c = _Cursor(content, _CHUNK_FIXED.size)
            compression = c.string()
            raw = decompress_chunk(compression, c.raw(c.u64()), size)
            if len(raw) != size:
                raise McapFormatError(f"decompressed to {len(raw)} bytes, header says {size}")
            if crc and zlib.crc32(raw) != crc:
                raise McapFormatError("CRC mismatch")
        except Exception as exc:  # zstd/lz4 raise their own error types on garbage
            result.chunks_skipped += 1
            result.problems.append(f"{where}: unreadable ({type(exc).__name__}: {exc}); chunk skipped, the rest kept")
            return
        offsets, others, stop = _locate_messages(raw, indexes)
        if stop != len(raw):
            result.problems.append(f"{where}: records corrupt from byte {stop} of the chunk; kept the messages before it")
        for op, offset, length in others:
            body = raw[offset + RECORD_PREFIX:offset + RECORD_PREFIX + length]
            try:
                self._learn_definition(op, body)
            except (McapFormatError, struct.error) as exc:
                result.problems.append(f"{where}: bad record (opcode {op}) inside: {exc}; skipped it")
        result.chunks_read += 1
        if len(offsets):
            result.blocks.append(_block_from_offsets(raw, offsets))
            result.block_bytes += len(raw)

    @staticmethod
    def _merge_unchunked(result: ScanResult) -> ScanResult:
        """Unchunked files give one block per message; join them so decoding stays in bulk."""
        singles = [b for b in result.blocks if len(b) == 1 and len(b.buffer) == b.data_start[0] + b.data_length[0]]
        if len(singles) > 1:
            others = [b for b in result.blocks if not (len(b) == 1 and len(b.buffer) == b.data_start[0] + b.data_length[0])]
            result.blocks = others + [concat_blocks(singles)]
        return result


class _Records:
    """The records of an open MCAP file of `size` bytes, each read at its offset: the 9-byte
    prefix first, the content only where it is wanted and no larger than a chunk may be."""

    def __init__(self, f, size: int, path: Path):
        self.f, self.size, self.path = f, size, path

    def header(self, pos: int, live: bool, result: ScanResult) -> tuple[int, int] | None:
        """(opcode, end) of the record at `pos`, or None if it is not all there (a truncation, unless live)."""
        if pos + RECORD_PREFIX > self.size:
            if pos < self.size and not live:
                result.problems.append(f"{self.path}: truncated at byte {pos} (a record header cut off); "
                                       "the data before it is kept")
            return None
        self.f.seek(pos)
        op, length = _RECORD_PREFIX.unpack(self.f.read(RECORD_PREFIX))
        end = pos + RECORD_PREFIX + length
        if end > self.size:
            if not live:
                result.problems.append(f"{self.path}: truncated at byte {pos} (record of {length} bytes, "
                                       f"{self.size - pos - RECORD_PREFIX} present); the data before it is kept")
            return None
        return op, end

    def content(self, op: int, pos: int, end: int, result: ScanResult) -> bytes | None:
        """The content of the record at `pos`: None for one nothing here uses (attachments,
        metadata, the summary: never read) and for one too large (a problem, a chunk counted skipped)."""
        if op not in _READ_OPS:
            return None
        length = end - pos - RECORD_PREFIX
        if length > MAX_RECORD_BYTES:
            if op == OP_CHUNK:
                result.chunks_skipped += 1
            result.problems.append(f"{self.path}: record (opcode {op}) at byte {pos} has {length} bytes, more than "
                                   f"the {MAX_RECORD_BYTES} read; skipped, the rest kept")
            return None
        self.f.seek(pos + RECORD_PREFIX)
        content = self.f.read(length)
        if len(content) != length:  # the file shrank while we read
            raise OSError(0, "shorter than when the scan began")
        return content


def concat_blocks(blocks: list[MessageBlock]) -> MessageBlock:
    """One block over the concatenated buffers (positions shifted), so many chunks decode in one go."""
    if len(blocks) == 1:
        return blocks[0]
    shifts = np.cumsum([0] + [len(b.buffer) for b in blocks[:-1]])
    return MessageBlock(
        buffer=np.concatenate([b.buffer for b in blocks]),
        channel_id=np.concatenate([b.channel_id for b in blocks]),
        log_time=np.concatenate([b.log_time for b in blocks]),
        publish_time=np.concatenate([b.publish_time for b in blocks]),
        data_start=np.concatenate([b.data_start + s for b, s in zip(blocks, shifts)]),
        data_length=np.concatenate([b.data_length for b in blocks]),
    )
