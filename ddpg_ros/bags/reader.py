"""From .mcap files to tables of observations and actions, decoded in bulk from the embedded schemas.

Which files: a bag directory gives the files its metadata.yaml lists (in that order) plus
any other .mcap in it (a killed recorder's metadata is stale or missing); a path to a .mcap
is read alone. Which topics: `.../observation` of type ddpg_ros_msgs/msg/Observation under
any namespace, and the ddpg_ros_msgs/msg/Action topic of the same namespace; all others are
noted and ignored. Each channel's layout is compiled from its own schema text, so a bag
written with an older or newer field list still decodes (as long as the fields we use are
there); a channel without a usable schema falls back to our local definition.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .cdr import Decoded, FieldOp, Sequence, UnsupportedLayout, compile_layout, decode_bulk
from .mcap_scan import Channel, MessageBlock, McapScanner
from .metadata import read_listed_files
from .msgdef import ACTION_TYPE, OBSERVATION_TYPE, MsgDefError, normalize_type_name, resolve_definitions
from .transitions import ActionTable, ObservationTable, concat_tables

# Each kind of message ("observation", "action": also the name of its vector field), the table it is
# read into and the fields a channel's schema must have for that.
TABLES = {"observation": ObservationTable, "action": ActionTable}
REQUIRED_FIELDS = {"observation": ("episode", "step", "observation", "reward", "terminated", "truncated"),
                   "action": ("episode", "step", "action")}
# Absent from older or foreign field lists: defaults apply (no fallback, version 0, not exploratory).
_OPTIONAL_FIELDS = ("header.stamp.sec", "header.stamp.nanosec", "header.frame_id", "fallback_action",
                    "policy_version", "exploratory")


def natural_key(name: str) -> tuple:
    """Sorts names with numbers by their value: robot2 before robot10, bag_2.mcap before bag_10.mcap."""
    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", name))


def unsupported_storage(path: Path) -> bool:
    """rosbag2's sqlite3 storage and file-compressed MCAP: not read here (one note per bag)."""
    return path.suffix == ".db3" or path.name.endswith(".mcap.zstd")


def discover_files(path: Path) -> tuple[list[Path], list[str]]:
    """The .mcap files of a bag directory or a single file, in recording order, and notes."""
    if path.is_file():
        return [path], []
    if not path.is_dir():
        return [], [f"{path}: no such file or directory; skipped"]
    listed, problem = read_listed_files(path)
    notes = [problem] if problem else []
    files: list[Path] = []
    for name in listed:
        candidate = path / name
        if unsupported_storage(candidate):
            continue
        if candidate.is_file():
            files.append(candidate)
        elif not (path / (name + ".zstd")).exists():
            notes.append(f"{candidate}: listed in metadata.yaml but missing; skipped")
    for candidate in sorted(path.glob("*.mcap"), key=lambda p: natural_key(p.name)):
        if candidate not in files:
            files.append(candidate)
    unsupported = sorted({p.name for p in path.iterdir() if unsupported_storage(p)}
                         | {n for n in listed if unsupported_storage(path / n)})
    if unsupported:
        # One line for the bag, in place of the metadata's storage note: what, and what to do.
        notes = [n for n in notes if n != problem] + [
            f"{path}: {', '.join(unsupported)}: sqlite3 storage and file-compressed MCAP are not read; "
            "skipped (convert the bag to MCAP with `ros2 bag convert`)"]
    return files, notes


@dataclass(frozen=True)
class ChannelRole:
    kind: str  # "observation" | "action" | "ignored"
    namespace: str = ""
    ops: tuple[FieldOp, ...] = ()
    reason: str = ""  # for ignored channels: why


def _namespace(topic: str) -> str:
    return topic.rsplit("/", 1)[0] if "/" in topic else ""


def classify_channel(channel: Channel, scanner: McapScanner) -> tuple[ChannelRole, str | None]:
    """What a channel is to us, and a note worth reporting (None if nothing is odd)."""
    schema = scanner.schemas.get(channel.schema_id)
    type_name = schema.name if schema is not None else ""
    try:
        type_name = normalize_type_name(type_name) if type_name else ""
    except MsgDefError:
        pass
    if type_name not in (OBSERVATION_TYPE, ACTION_TYPE):
        return ChannelRole("ignored", reason=f"{channel.topic} ({type_name or 'no schema'})"), None
    kind = "observation" if type_name == OBSERVATION_TYPE else "action"
    if kind == "observation" and channel.topic.rsplit("/", 1)[-1] != "observation":
        return ChannelRole("ignored", reason=f"{channel.topic} ({type_name}, not named 'observation')"), None
    where = f"{scanner.path}: topic {channel.topic}"
    if channel.message_encoding != "cdr":
        return ChannelRole("ignored", reason=f"{channel.topic}"), f"{where}: message encoding {channel.message_encoding!r} is not cdr; skipped"
    note = None
    text = None
    if schema is not None and schema.encoding == "ros2msg" and schema.data:
        text = schema.data.decode("utf-8", errors="replace")
    else:
        note = f"{where}: no ros2msg schema in the file; decoding with the local {type_name} definition"
    try:
        ops = compile_layout(resolve_definitions(text, type_name), type_name)
    except (MsgDefError, UnsupportedLayout) as exc:
        return ChannelRole("ignored", reason=channel.topic), f"{where}: schema not usable ({exc}); skipped"
    paths = {op.path: op for op in ops}
    missing = [f for f in REQUIRED_FIELDS[kind] if f not in paths]
    if missing or paths[kind].kind != "sequence":
        return ChannelRole("ignored", reason=channel.topic), (
            f"{where}: schema lacks {missing or [kind + ' as a sequence']}; skipped"
        )
    return ChannelRole(kind, _namespace(channel.topic), tuple(ops)), note


@dataclass
class DecodedTables:
    """What one batch of blocks held, per namespace."""

    observations: dict[str, ObservationTable] = field(default_factory=dict)
    actions: dict[str, ActionTable] = field(default_factory=dict)
    env_ids: dict[str, str] = field(default_factory=dict)  # header.frame_id of a first observation
    malformed: int = 0  # messages cut short or with a vector of another length than the stream's
    ignored: dict[str, int] = field(default_factory=dict)  # "topic (type)" -> messages


def _stamp_ns(decoded: Decoded, n: int) -> np.ndarray:
    sec = decoded.columns.get("header.stamp.sec")
    nsec = decoded.columns.get("header.stamp.nanosec")
    if sec is None or nsec is None:
        return np.zeros(n, dtype=np.int64)
    return sec.astype(np.int64) * 1_000_000_000 + nsec.astype(np.int64)


def _vector(sequence: Sequence, width: int | None) -> tuple[np.ndarray, np.ndarray, int]:
    """(rows with the stream's width, their float32 values, the width)."""
    if width is None:
        width = sequence.modal_width()
    mask, values = sequence.rows_of_width(width)
    return mask, values.astype(np.float32, copy=False), width


def decode_block(
    block: MessageBlock,
    roles: dict[int, ChannelRole],
    widths: dict[tuple[str, str], int],
) -> DecodedTables:
    """Decodes the observation and action messages of a block; `widths` fixes each stream's
    vector length on first sight ((kind, namespace) -> width) and is updated in place."""
    out = DecodedTables()
    channel_ids = np.unique(block.channel_id)
    single = len(channel_ids) == 1
    for channel_id in channel_ids.tolist():
        role = roles.get(channel_id)
        rows = slice(None) if single else np.flatnonzero(block.channel_id == channel_id)
        if role is None or role.kind == "ignored":
            label = role.reason if role is not None else f"channel {channel_id} (undeclared)"
            out.ignored[label] = out.ignored.get(label, 0) + (len(block) if single else len(rows))
            continue
        decoded, index, values = _decode_channel(block, rows, role, widths)
        out.malformed += len(decoded.valid) - len(index)
        tables = out.observations if role.kind == "observation" else out.actions
        tables[role.namespace] = concat_tables([tables.get(role.namespace), _table(role.kind, decoded, index, values)])
        frame_ids = decoded.strings.get("header.frame_id")
        if role.kind == "observation" and role.namespace not in out.env_ids and frame_ids is not None and len(index):
            out.env_ids[role.namespace] = frame_ids.get(int(index[0]))
    return out


def _decode_channel(
    block: MessageBlock,
    rows: slice | np.ndarray,
    role: ChannelRole,
    widths: dict[tuple[str, str], int],
) -> tuple[Decoded, np.ndarray, np.ndarray]:
    """Decodes one channel's messages: (all of them decoded, the rows kept, their vectors). Rows
    cut short or with a vector of another width than the stream's are not kept."""
    wanted = set(REQUIRED_FIELDS[role.kind] + _OPTIONAL_FIELDS)
    decoded = decode_bulk(list(role.ops), block.buffer, block.data_start[rows], block.data_length[rows], wanted)
    key = (role.kind, role.namespace)
    mask, values, width = _vector(decoded.sequences[role.kind], widths.get(key))
    widths.setdefault(key, width)
    keep = decoded.valid & mask
    index = np.flatnonzero(keep)
    if len(index) < len(keep):
        # values holds the rows of the right width only; pick the kept ones among them.
        values = values[np.cumsum(mask)[index] - 1]
    return decoded, index, values


def _table(kind: str, decoded: Decoded, index: np.ndarray, values: np.ndarray) -> ObservationTable | ActionTable:
    """The kept rows (`index`) of one channel's decoded messages as the table of their `kind`: its
    vector `values`, its stamp, and each other column from the field of that name (zeros where
    an optional field is not in the channel's schema)."""
    table_type = TABLES[kind]
    n = len(decoded.valid)
    columns = {kind: values, "stamp_ns": _stamp_ns(decoded, n)[index]}
    for name, dtype in table_type.DTYPES.items():
        if name not in columns:
            column = decoded.columns.get(name)
            columns[name] = (column[index] if column is not None else np.zeros(len(index))).astype(dtype)
    return table_type(**columns)
