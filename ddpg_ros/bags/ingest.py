"""Bags in, transitions out: one-shot (`load_transitions`) or incremental (`BagIngestor.poll`).

The incremental form is for `trainer bags --watch`: each poll rediscovers the files of the
watched bag directories (the recorder splits into new ones), reads from every file only
what was added since the last poll (whole chunks; a chunk still being written waits), and
returns only the new transitions. Episode tails whose next observation has not been
recorded yet are held back and joined by a later poll, and so are rows waiting for a partner
the recorder wrote late (with several loops, an action up to ~1000 of its loop's steps after
its observation): they count as lost only once 4096 later ones of their loop have been read.
`poll(final=True)` (or `close()`) settles everything and counts what never got joined.

Each loop is joined on its own: the observations on `<ns>/observation` with the actions on
`<ns>/action` of the same bag only (a recorder with namespaces:=['/robot1', '/robot2'] writes
two loops whose (episode, step) keys are the same numbers); `loop_summaries` gives each
loop's transitions and losses.

Nothing here raises on bad input: unreadable, truncated or foreign files and chunks are
skipped with a line in `IngestStats.problems` (nothing is logged: the caller shows them, as
`trainer bags` prints each new one after a poll), and everything valid around them is kept.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

import numpy as np

from .mcap_scan import MessageBlock, McapScanner, ScanResult, concat_blocks
from .reader import (
    ChannelRole, DecodedTables, classify_channel, decode_block, discover_files, natural_key, unsupported_storage,
)
from .transitions import (
    ActionTable,
    JoinStats,
    ObservationTable,
    Transitions,
    concat_tables,
    join_transitions,
)


@dataclass
class StreamInfo:
    """One recorded control loop: a bag (or bare file) and a namespace within it."""

    bag: str
    namespace: str
    env_id: str = ""  # header.frame_id of its observations (the gymnasium env id)
    obs_dim: int | None = None
    act_dim: int | None = None
    transitions: int = 0
    skipped: str = ""  # why its transitions were not returned, if so
    join: JoinStats = field(default_factory=JoinStats)  # its own share of IngestStats.join


@dataclass
class IngestStats:
    files_read: list[str] = field(default_factory=list)
    files_skipped: dict[str, str] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    chunks_read: int = 0
    chunks_skipped: int = 0
    observations: int = 0
    actions: int = 0
    malformed_messages: int = 0
    ignored_topics: dict[str, int] = field(default_factory=dict)  # "topic (type)" -> messages
    join: JoinStats = field(default_factory=JoinStats)
    streams: dict[str, StreamInfo] = field(default_factory=dict)

    @property
    def transitions(self) -> int:
        return self.join.transitions

    def summary(self) -> str:
        j = self.join
        lines = [
            f"{len(self.files_read)} files read, {len(self.files_skipped)} skipped; "
            f"{self.chunks_read} chunks read, {self.chunks_skipped} skipped",
            f"{self.observations} observations, {self.actions} actions, {self.malformed_messages} malformed messages",
            j.outcome(),
            j.losses(),
        ]
        for info in self.streams.values():
            lines.append(
                f"stream {info.bag} {info.namespace or '/'}: env {info.env_id or '?'}, obs dim {info.obs_dim}, "
                f"act dim {info.act_dim}, {info.transitions} transitions" + (f" (skipped: {info.skipped})" if info.skipped else "")
            )
        lines += [f"problem: {p}" for p in self.problems]
        return "\n".join(lines)


@dataclass
class _FileState:
    scanner: McapScanner
    bag: str
    roles: dict[int, ChannelRole] = field(default_factory=dict)
    used: bool = False  # held at least one observation or action channel
    reported_foreign: bool = False


@dataclass
class _Queue:
    """A stream's rows of one kind (its observations, or its actions) on their way to the join:
    those read since the last one, and those it held back for a later one."""

    table_type: type[ObservationTable] | type[ActionTable]
    new: list = field(default_factory=list)
    pending: ObservationTable | ActionTable | None = None
    width: int | None = None  # of the vector, once a table has been read

    def add(self, table: ObservationTable | ActionTable) -> None:
        self.new.append(table)
        self.width = table.width

    def take(self) -> ObservationTable | ActionTable:
        """What waits (held back, then new) as one table; an empty one where nothing does."""
        table = concat_tables([self.pending, *self.new])
        self.new = []
        return table if table is not None else self.table_type.empty(self.width or 0)


@dataclass
class _StreamState:
    info: StreamInfo
    number: int  # Transitions.stream of its transitions: the order streams were first read in
    observations: _Queue = field(default_factory=lambda: _Queue(ObservationTable))
    actions: _Queue = field(default_factory=lambda: _Queue(ActionTable))


class BagIngestor:
    """Reads bag directories and .mcap files into transitions, incrementally."""

    def __init__(self, paths: Iterable[str | os.PathLike[str]], *, batch_bytes: int = 32 << 20):
        self.paths = [Path(p) for p in paths]
        self.batch_bytes = batch_bytes
        self.stats = IngestStats()
        self.obs_dim: int | None = None
        self.act_dim: int | None = None
        self._files: dict[Path, _FileState] = {}
        self._streams: dict[tuple[str, str], _StreamState] = {}
        self._widths: dict[tuple[str, str, str], int] = {}
        self._reported: set[str] = set()

    # -- reporting --------------------------------------------------------------------------

    def _problem(self, message: str) -> None:
        if message not in self._reported:
            self._reported.add(message)
            self.stats.problems.append(message)

    def _skip_file(self, path: Path, reason: str) -> None:
        if str(path) not in self.stats.files_skipped:
            self.stats.files_skipped[str(path)] = reason
            self._problem(f"{path}: {reason}" if not reason.startswith(str(path)) else reason)

    # -- the work ---------------------------------------------------------------------------

    def poll(self, final: bool = False) -> Transitions:
        """Transitions from data not seen by earlier polls; final=True settles all that waits."""
        for root in (bag for path in self.paths for bag in bags_under(path)):
            files, notes = discover_files(root)
            for note in notes:
                self._problem(note)
            if not files and final and root.is_dir() and not any(map(unsupported_storage, root.iterdir())):
                self._problem(f"{root}: no .mcap files")
            bag = str(root)
            for path in files:
                state = self._files.get(path)
                if state is None:
                    state = self._files[path] = _FileState(McapScanner(path), bag)
                self._read_file(state, live=not final)
        return self._join(final)

    def close(self) -> Transitions:
        return self.poll(final=True)

    def _read_file(self, state: _FileState, live: bool) -> None:
        """What is new in one file, scanned and decoded `batch_bytes` of blocks at a time."""
        scanner = state.scanner
        while not (scanner.finished or scanner.broken):
            result = scanner.scan(live=live, max_bytes=self.batch_bytes)
            self._take_scan(state, result)
            if not result.more:
                break
        done = scanner.finished or not live
        if done and not scanner.broken and not state.used and not state.reported_foreign:
            state.reported_foreign = True
            topics = ", ".join(sorted({c.topic for c in scanner.channels.values()})) or "none"
            self._skip_file(scanner.path, f"{scanner.path}: no ddpg_ros_msgs Observation/Action topics (topics: {topics}); skipped")
            if str(scanner.path) in self.stats.files_read:
                self.stats.files_read.remove(str(scanner.path))

    def _take_scan(self, state: _FileState, result: ScanResult) -> None:
        """One scan's counts, problems and channels into the stats, and its blocks decoded."""
        scanner = state.scanner
        self.stats.chunks_read += result.chunks_read
        self.stats.chunks_skipped += result.chunks_skipped
        for problem in result.problems:
            self._problem(problem)
        if scanner.broken:
            self.stats.files_skipped.setdefault(str(scanner.path), result.problems[-1] if result.problems else "unreadable")
            return
        for channel_id, channel in scanner.channels.items():
            if channel_id not in state.roles:
                role, note = classify_channel(channel, scanner)
                state.roles[channel_id] = role
                state.used |= role.kind != "ignored"
                if note:
                    self._problem(note)
        if result.blocks:
            if str(scanner.path) not in self.stats.files_read:
                self.stats.files_read.append(str(scanner.path))
            self._decode(state, result.blocks)

    def _decode(self, state: _FileState, blocks: list[MessageBlock]) -> None:
        widths = {(k, ns): w for (bag, k, ns), w in self._widths.items() if bag == state.bag}
        tables: DecodedTables = decode_block(concat_blocks(blocks), state.roles, widths)
        for (kind, ns), width in widths.items():
            self._widths.setdefault((state.bag, kind, ns), width)
        self.stats.malformed_messages += tables.malformed
        for label, count in tables.ignored.items():
            self.stats.ignored_topics[label] = self.stats.ignored_topics.get(label, 0) + count
        for ns, table in tables.observations.items():
            self._stream(state.bag, ns).observations.add(table)
        for ns, table in tables.actions.items():
            self._stream(state.bag, ns).actions.add(table)
        self.stats.observations += sum(map(len, tables.observations.values()))
        self.stats.actions += sum(map(len, tables.actions.values()))
        for ns, env_id in tables.env_ids.items():
            info = self._stream(state.bag, ns).info
            info.env_id = info.env_id or env_id

    def _stream(self, bag: str, namespace: str) -> _StreamState:
        key = (bag, namespace)
        if key not in self._streams:
            self._streams[key] = _StreamState(StreamInfo(bag, namespace), len(self._streams))
            self.stats.streams[f"{bag}:{namespace or '/'}"] = self._streams[key].info
        return self._streams[key]

    def _join(self, final: bool) -> Transitions:
        parts: list[Transitions] = []
        for stream in self._streams.values():
            if not (stream.observations.new or stream.actions.new or (final and stream.observations.pending is not None)):
                continue
            info = stream.info
            info.obs_dim, info.act_dim = stream.observations.width, stream.actions.width
            result = join_transitions(stream.observations.take(), stream.actions.take(), final=final)
            stream.observations.pending = result.pending_observations
            stream.actions.pending = result.pending_actions
            self.stats.join.add(result.stats)
            info.join.add(result.stats)
            if not len(result.transitions):
                continue
            obs_dim, act_dim = result.transitions.obs.shape[1], result.transitions.actions.shape[1]
            if self.obs_dim is None:
                self.obs_dim, self.act_dim = obs_dim, act_dim
            if (obs_dim, act_dim) != (self.obs_dim, self.act_dim):
                info.skipped = f"dims ({obs_dim}, {act_dim}) differ from the first stream's ({self.obs_dim}, {self.act_dim})"
                self._problem(f"{info.bag} {info.namespace or '/'}: {info.skipped}; its transitions are skipped")
                self.stats.join.transitions -= len(result.transitions)
                info.join.transitions -= len(result.transitions)
                continue
            info.transitions += len(result.transitions)
            result.transitions.stream = np.full(len(result.transitions), stream.number, np.uint32)
            parts.append(result.transitions)
        if not parts:
            return Transitions.empty(self.obs_dim or 0, self.act_dim or 0)
        return Transitions.concatenate(parts)


def loop_summaries(streams: dict[str, StreamInfo]) -> list[str]:
    """One line per loop (a namespace: its observations joined with its own actions only), over
    every bag it was recorded into: its transitions, episodes and losses."""
    loops: dict[str, JoinStats] = {}
    for info in streams.values():
        loops.setdefault(info.namespace or "/", JoinStats()).add(info.join)
    return [f"loop {ns}: {loops[ns].outcome()}; {loops[ns].losses()}" for ns in sorted(loops, key=natural_key)]


def has_bag_data(path: str | os.PathLike[str]) -> bool:
    """Whether there is anything to read at `path` yet (what `trainer bags --watch` waits for):
    a file, or .mcap files in a bag directory or in the bag directories of a run folder."""
    path = Path(path)
    if path.is_file():
        return True
    return path.is_dir() and (_holds_mcap(path) or any(path.glob("*/*.mcap")))


def _holds_mcap(folder: Path) -> bool:
    return any(folder.glob("*.mcap"))


def _is_bag(path: Path) -> bool:
    return (path / "metadata.yaml").is_file() or _holds_mcap(path)


def bags_under(path: Path) -> list[Path]:
    """A bag directory or file is itself; a folder of bag directories (a run folder a recorder
    adds bags to) is each of them, as found at this poll."""
    if path.is_dir() and not _is_bag(path):
        bags = sorted((p for p in path.iterdir() if p.is_dir() and _is_bag(p)), key=lambda p: p.name)
        if bags:
            return bags
    return [path]


def load_transitions(paths: Iterable[str | os.PathLike[str]]) -> tuple[Transitions, IngestStats]:
    """Every transition in these bag directories and .mcap files, and what was found on the way."""
    ingestor = BagIngestor(paths)
    transitions = ingestor.poll(final=True)
    return transitions, ingestor.stats
