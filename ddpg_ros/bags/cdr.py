"""Bulk CDR decoding: many messages of one type at once, with numpy, from the type's definition.

A ROS 2 message serialises as a 4-byte encapsulation header and then its fields in order,
each primitive aligned to its size (at most 8, or 4 in XCDR2) relative to the end of that
header; strings and sequences are a uint32 count followed by their elements. So a message
made of primitives, fixed arrays, strings and sequences of primitives (all that Observation,
Action, Header and JointState use) can be walked for all messages together: one position
per message, advanced field by field with vectorised arithmetic, each field read for all
messages with one gather. Variable lengths (frame_id, the observation vector) only make the
positions differ per message; they cost nothing extra.

Types with sequences of strings or of messages are not supported by this fast path
(`UnsupportedLayout`); the bag reader only needs our two types.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .gather import gather, gather_ragged
from .msgdef import MessageDefinition

_PRIMITIVE_DTYPES = {
    "bool": "u1", "byte": "u1", "char": "u1", "int8": "i1", "uint8": "u1",
    "int16": "i2", "uint16": "u2", "int32": "i4", "uint32": "u4",
    "int64": "i8", "uint64": "u8", "float32": "f4", "float64": "f8",
}

# Encapsulation identifiers (second byte of the header): plain CDR and XCDR2, each BE/LE.
_ENCAPSULATIONS = {0x00: (">", 8), 0x01: ("<", 8), 0x06: (">", 4), 0x07: ("<", 4)}


class UnsupportedLayout(ValueError):
    pass


@dataclass(frozen=True)
class FieldOp:
    kind: str  # "scalar" | "array" | "string" | "sequence"
    path: str  # dotted, e.g. "header.stamp.sec"
    code: str = ""  # numpy type code without byte order ("f4"); "" for strings
    count: int = 1  # elements of a fixed array
    is_bool: bool = False


def compile_layout(definitions: dict[str, MessageDefinition], root: str) -> list[FieldOp]:
    """The flat list of wire fields of `root`, nested messages inlined."""
    ops: list[FieldOp] = []

    def add(type_name: str, prefix: str, depth: int) -> None:
        if depth > 32:
            raise UnsupportedLayout(f"{root}: nesting too deep")
        definition = definitions.get(type_name)
        if definition is None:
            raise UnsupportedLayout(f"{root}: no definition for {type_name}")
        for f in definition.fields:
            path = prefix + f.name
            if f.type_name == "wstring":
                raise UnsupportedLayout(f"{root}.{path}: wstring")
            if f.type_name == "string":
                if f.is_array and f.array_length is None:
                    raise UnsupportedLayout(f"{root}.{path}: sequence of strings")
                for i in range(f.array_length if f.is_array else 1):
                    ops.append(FieldOp("string", f"{path}[{i}]" if f.is_array else path))
            elif f.is_primitive:
                code = _PRIMITIVE_DTYPES[f.type_name]
                is_bool = f.type_name == "bool"
                if not f.is_array:
                    ops.append(FieldOp("scalar", path, code, 1, is_bool))
                elif f.array_length is None:
                    ops.append(FieldOp("sequence", path, code, 1, is_bool))
                else:
                    ops.append(FieldOp("array", path, code, f.array_length, is_bool))
            else:
                if f.is_array and f.array_length is None:
                    raise UnsupportedLayout(f"{root}.{path}: sequence of {f.type_name}")
                if f.is_array:
                    for i in range(f.array_length or 0):
                        add(f.type_name, f"{path}[{i}].", depth + 1)
                else:
                    add(f.type_name, path + ".", depth + 1)

    add(root, "", 0)
    return ops


@dataclass
class Sequence:
    """A primitive sequence field for n messages: `values` (n, w) when all have w elements,
    else flat with `counts` telling how many belong to each message."""

    values: np.ndarray
    counts: np.ndarray  # (n,) int64
    uniform: bool

    def rows_of_width(self, width: int) -> tuple[np.ndarray, np.ndarray]:
        """(mask of messages with exactly `width` elements, their values as (k, width))."""
        mask = self.counts == width
        if self.uniform:
            return mask, self.values[mask] if not mask.all() else self.values
        ends = np.cumsum(self.counts)
        starts = ends - self.counts
        picked = starts[mask]
        if width == 0:
            return mask, np.zeros((len(picked), 0), dtype=self.values.dtype)
        return mask, self.values[picked[:, None] + np.arange(width)]

    def modal_width(self) -> int:
        if len(self.counts) == 0:
            return 0
        values, freq = np.unique(self.counts, return_counts=True)
        return int(values[np.argmax(freq)])


@dataclass
class StringRefs:
    """Where each message's string bytes are (decoded to str only on request)."""

    buffer: np.ndarray
    start: np.ndarray
    length: np.ndarray  # without the terminating NUL

    def get(self, i: int) -> str:
        s = int(self.start[i])
        return bytes(self.buffer[s:s + int(self.length[i])]).decode("utf-8", errors="replace")


@dataclass
class Decoded:
    valid: np.ndarray  # (n,) bool: the message had all its fields within its bytes
    columns: dict[str, np.ndarray] = field(default_factory=dict)
    sequences: dict[str, Sequence] = field(default_factory=dict)
    strings: dict[str, StringRefs] = field(default_factory=dict)
    unsupported_encapsulation: int = 0


def _align(pos: np.ndarray, alignment: int) -> np.ndarray:
    return (pos + (alignment - 1)) & -alignment


def decode_bulk(
    ops: list[FieldOp],
    buf: np.ndarray,
    data_start: np.ndarray,
    data_length: np.ndarray,
    wanted: set[str] | None = None,
) -> Decoded:
    """Decodes the messages buf[data_start[i] : data_start[i] + data_length[i]] (all of one type).

    Only fields in `wanted` (all when None) are gathered; the others are stepped over.
    """
    n = len(data_start)
    if n == 0:
        return Decoded(np.zeros(0, dtype=bool))
    header = gather(buf, data_start, np.dtype("u1"), 2)
    encapsulation = np.where(header[:, 0] == 0, header[:, 1], 0xFF)
    groups = np.unique(encapsulation)
    if len(groups) == 1 and int(groups[0]) in _ENCAPSULATIONS:
        order, max_align = _ENCAPSULATIONS[int(groups[0])]
        return _decode_group(ops, buf, data_start, data_length, order, max_align, wanted)
    # Mixed or unknown encapsulations (rare): decode each known kind apart, then put back in order.
    parts, unsupported = [], 0
    for enc in groups.tolist():
        rows = np.flatnonzero(encapsulation == enc)
        if enc not in _ENCAPSULATIONS:
            unsupported += len(rows)
            continue
        order, max_align = _ENCAPSULATIONS[enc]
        parts.append((rows, _decode_group(ops, buf, data_start[rows], data_length[rows], order, max_align, wanted)))
    out = _in_message_order(parts, n, buf)
    out.unsupported_encapsulation = unsupported
    return out


def _in_message_order(parts: list[tuple[np.ndarray, Decoded]], n: int, buf: np.ndarray) -> Decoded:
    """Parts decoded apart ((rows among the n messages, what they decoded to)) as one Decoded of
    the n messages in their order; a message in no part is not valid."""
    out = Decoded(np.zeros(n, dtype=bool))
    for rows, part in parts:
        out.valid[rows] = part.valid
        for name, column in part.columns.items():
            full = out.columns.setdefault(name, np.zeros((n, *column.shape[1:]), dtype=column.dtype))
            full[rows] = column
        for name, refs in part.strings.items():
            full_refs = out.strings.setdefault(name, StringRefs(buf, np.zeros(n, np.int64), np.zeros(n, np.int64)))
            full_refs.start[rows] = refs.start
            full_refs.length[rows] = refs.length
    for name in {name for _, part in parts for name in part.sequences}:
        out.sequences[name] = _sequence_in_message_order([(rows, part.sequences[name]) for rows, part in parts], n)
    return out


def _sequence_in_message_order(parts: list[tuple[np.ndarray, Sequence]], n: int) -> Sequence:
    counts = np.zeros(n, dtype=np.int64)
    pieces: list[np.ndarray] = [np.zeros(0)] * n
    for rows, seq in parts:
        counts[rows] = seq.counts
        flat = seq.values.reshape(-1) if seq.uniform else seq.values
        for row, piece in zip(rows.tolist(), np.split(flat, np.cumsum(seq.counts)[:-1])):
            pieces[row] = piece
    dtype = parts[0][1].values.dtype
    return Sequence(np.concatenate([p.astype(dtype) for p in pieces]), counts, False)


def _decode_group(
    ops: list[FieldOp],
    buf: np.ndarray,
    data_start: np.ndarray,
    data_length: np.ndarray,
    order: str,
    max_align: int,
    wanted: set[str] | None,
) -> Decoded:
    """Decodes messages of one encapsulation (`order`: its byte order, `max_align`: its largest
    alignment), walking all of them field by field."""
    walk = _Walk(buf, data_start, data_length, order, max_align)
    out = Decoded(walk.valid)
    for op in ops:
        read = wanted is None or op.path in wanted
        if op.kind in ("scalar", "array"):
            values = walk.fixed(op, read)
            if read:
                out.columns[op.path] = values
        elif op.kind == "string":
            refs = walk.string(read)
            if read:
                out.strings[op.path] = refs
        else:  # sequence of primitives
            sequence = walk.sequence(op, read)
            if read:
                out.sequences[op.path] = sequence
    out.valid = walk.valid
    return out


class _Walk:
    """n messages' bodies walked together, one field at a time: where each message is (`pos`,
    from the end of its encapsulation header), and whether it has held every field so far."""

    def __init__(self, buf: np.ndarray, data_start: np.ndarray, data_length: np.ndarray, order: str, max_align: int):
        self.buf, self.order, self.max_align = buf, order, max_align
        self.body = data_start.astype(np.int64) + 4
        self.body_length = data_length.astype(np.int64) - 4
        self.valid = self.body_length >= 0
        self.pos = np.zeros(len(self.body), dtype=np.int64)

    def fixed(self, op: FieldOp, read: bool) -> np.ndarray | None:
        """Past a scalar or fixed array; its values (native byte order), if `read`."""
        dtype = np.dtype(self.order + op.code)
        self.pos = _align(self.pos, min(dtype.itemsize, self.max_align))
        size = dtype.itemsize * op.count
        self.valid &= self.pos + size <= self.body_length
        values = None
        if read:
            values = gather(self.buf, self.body + self.pos, dtype, op.count if op.kind == "array" else 1)
            values = values.astype(bool) if op.is_bool else values.astype(dtype.newbyteorder("="))
        self.pos = self.pos + size
        return values

    def string(self, read: bool) -> StringRefs | None:
        """Past a string; where its bytes are, if `read`."""
        length = self._count()
        self.valid &= self.pos + length <= self.body_length
        length = np.where(self.valid, length, 0)
        refs = StringRefs(self.buf, self.body + self.pos, np.maximum(length - 1, 0)) if read else None
        self.pos = self.pos + length
        return refs

    def sequence(self, op: FieldOp, read: bool) -> Sequence | None:
        """Past a sequence of primitives; its values, if `read`."""
        dtype = np.dtype(self.order + op.code)
        count = self._count()
        alignment = min(dtype.itemsize, self.max_align)
        if alignment > 1:  # an empty sequence is not padded
            self.pos = np.where(count > 0, _align(self.pos, alignment), self.pos)
        self.valid &= self.pos + count * dtype.itemsize <= self.body_length
        count = np.where(self.valid, count, 0)
        sequence = self._gather_sequence(dtype, count, op.is_bool) if read else None
        self.pos = self.pos + count * dtype.itemsize
        return sequence

    def _count(self) -> np.ndarray:
        """Past the uint32 count of a string or sequence: the counts (0 in a message cut short before it)."""
        self.pos = _align(self.pos, 4)
        self.valid &= self.pos + 4 <= self.body_length
        stored = gather(self.buf, self.body + self.pos, np.dtype(self.order + "u4"))
        count = np.where(self.valid, stored.astype(np.int64), 0)
        self.pos = self.pos + 4
        return count

    def _gather_sequence(self, dtype: np.dtype, count: np.ndarray, is_bool: bool) -> Sequence:
        native = dtype.newbyteorder("=")
        first = int(count[0])
        if np.all(count == first):
            values = gather(self.buf, self.body + self.pos, dtype, first).reshape(len(count), first)
            return Sequence(_cast(values, native, is_bool), count, True)
        flat = gather_ragged(self.buf, self.body + self.pos, count, dtype)
        return Sequence(_cast(flat, native, is_bool), count, False)


def _cast(values: np.ndarray, native: np.dtype, is_bool: bool) -> np.ndarray:
    return values.astype(bool) if is_bool else values.astype(native, copy=False)
