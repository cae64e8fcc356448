"""Reading one fixed-size little field out of many byte positions at once.

The bulk decoders work on whole decompressed chunks as one uint8 array; a field of k bytes
at n positions is one row gather from a zero-copy sliding window view of width k (numpy
copies each row as one block), viewed as the field's dtype. Positions are clipped, so
garbage positions (from a corrupt message) read garbage, never past the buffer; callers
carry a validity mask for those.
"""

from __future__ import annotations

import numpy as np


def gather_bytes(buf: np.ndarray, positions: np.ndarray, width: int) -> np.ndarray:
    """(n, width) uint8: the bytes buf[p : p + width] for each p in positions."""
    if width == 0 or len(positions) == 0:
        return np.zeros((len(positions), width), dtype=np.uint8)
    if len(buf) < width:
        buf = np.concatenate((buf, np.zeros(width - len(buf), dtype=np.uint8)))
    windows = np.lib.stride_tricks.sliding_window_view(buf, width)
    return windows[np.clip(positions, 0, len(buf) - width)]


def gather(buf: np.ndarray, positions: np.ndarray, dtype: np.dtype, count: int = 1) -> np.ndarray:
    """`count` values of `dtype` at each position: shape (n,) when count is 1, else (n, count)."""
    dtype = np.dtype(dtype)
    raw = gather_bytes(buf, positions, dtype.itemsize * count)
    values = raw.view(dtype)
    return values.reshape(len(positions)) if count == 1 else values.reshape(len(positions), count)


def gather_ragged(buf: np.ndarray, positions: np.ndarray, counts: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """The concatenation of counts[i] values of dtype at positions[i], for all i (flat)."""
    dtype = np.dtype(dtype)
    size = dtype.itemsize
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, dtype=dtype)
    # Element j of message i sits at positions[i] + j * size: build all element starts at once.
    starts = np.repeat(positions.astype(np.int64) - np.concatenate(([0], np.cumsum(counts)[:-1])) * size, counts)
    starts += np.arange(total, dtype=np.int64) * size
    return gather(buf, starts, dtype)
