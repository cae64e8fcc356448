"""A safetensors file's header, read from its bytes before any tensor is (no torch).

The file is an 8-byte little-endian header length, a JSON header naming each tensor's dtype,
shape and byte range (and a `__metadata__` of strings), then the tensors' bytes. Reading the
header alone lets a checkpoint's tensors be compared with what its metadata builds before
safetensors copies a byte, so a header that claims a huge tensor is refused unread. Every
problem is a ValueError with its reason; ddpg_ros.ddpg.checkpoint says which file it is.
"""

from __future__ import annotations

import json
import math


def read_header(data: bytes) -> tuple[dict, dict]:
    """(the tensor entries by name, the `__metadata__` dict) of a safetensors file's bytes."""
    if len(data) < 8:
        raise ValueError(f"{len(data)} bytes, fewer than a header length's 8")
    length = int.from_bytes(data[:8], "little")
    if length > len(data) - 8:
        raise ValueError(f"a header of {length} bytes in a file of {len(data)}")
    header = parse_json(data[8:8 + length], "the header")
    if not isinstance(header, dict):
        raise ValueError(f"the header is a JSON {type(header).__name__}, not an object")
    metadata = header.pop("__metadata__", {})
    if not isinstance(metadata, dict):
        raise ValueError(f"the header's __metadata__ is a JSON {type(metadata).__name__}, not an object")
    return header, metadata


def parse_json(text: bytes | str, what: str):
    """`text` as JSON with only finite numbers (Python's json takes NaN, Infinity and 1e999)."""
    try:
        value = json.loads(text)
    except RecursionError:
        raise ValueError(f"{what} nests deeper than Python's JSON parser goes") from None
    except ValueError as exc:  # JSONDecodeError, UnicodeDecodeError
        raise ValueError(f"{what} is not JSON: {exc}") from None
    if _holds_non_finite(value):
        raise ValueError(f"{what} holds a number that is not finite (NaN, Infinity or beyond 1.8e308)")
    return value


def _holds_non_finite(value) -> bool:
    """Whether any float in the decoded JSON `value` is NaN or infinite (walked without recursion:
    what the parser nests, a recursive walk could not follow)."""
    pending = [value]
    while pending:
        item = pending.pop()
        if isinstance(item, float) and not math.isfinite(item):
            return True
        if isinstance(item, dict):
            pending.extend(item.values())
        elif isinstance(item, list):
            pending.extend(item)
    return False


def mismatch(entries: dict, expected: dict[str, tuple[str, list[int]]]) -> str | None:
    """Why the header's tensor `entries` are not `expected` (name -> (safetensors dtype, shape)), or None."""
    missing = sorted(set(expected) - set(entries))
    unexpected = sorted(set(entries) - set(expected))
    wrong = [f"{name}: file {_described(entries[name])[:80]} vs model {dtype} {tuple(shape)}"
             for name, (dtype, shape) in expected.items()
             if name in entries and _described(entries[name]) != f"{dtype} {tuple(shape)}"]
    if not (missing or unexpected or wrong):
        return None
    return (f"missing {missing[:3]}, unexpected {[name[:80] for name in unexpected[:3]]}, "
            f"wrong shapes {wrong[:3]}")


def _described(entry) -> str:
    """A header entry's dtype and shape as `mismatch` compares them (so a shape of 3.0 is not 3)."""
    if not isinstance(entry, dict) or not isinstance(entry.get("shape"), list):
        return repr(entry)
    return f"{entry.get('dtype')} {tuple(entry['shape'])}"
