"""A chunk's records decompressed, never to more than a fixed limit, whatever the file claims.

An MCAP chunk says how large its records are once decompressed, and a zstd frame may say so
again in its own header; both are the file's word. zstandard's one-shot decompress allocates a
frame header's content size and ignores max_output_size, and lz4.frame.decompress has no limit
at all: a 32 kB zstd frame of zeros, or a 4.4 MB lz4 one, decompresses to 1 GiB. Here a chunk
that claims more than MAX_CHUNK_BYTES is refused before anything is decompressed, and one that
claims less is decompressed by streaming, at most one byte past its claim, so a chunk lying
about its size costs at most that claim.
"""

from __future__ import annotations

import io

# The largest decompressed chunk read. The recorder closes a chunk at chunk_size (1 MiB by
# default) and rosbag2's MCAP storage at 768 KiB, a chunk outgrowing that by its last message
# only: 256 MiB leaves room for any of them and for a log of camera images or point clouds (a
# few MiB to tens of MiB a message), and is what one chunk of a hostile file can make us hold.
MAX_CHUNK_BYTES = 256 << 20


class ChunkSizeError(ValueError):
    """A chunk whose records are, or would decompress to, more than allowed or claimed."""


def decompress_chunk(compression: str, data: bytes, claimed: int) -> bytes:
    """The records of a chunk compressed with `compression` ("", "zstd", "lz4") that claims
    `claimed` bytes decompressed: exactly that many, or ChunkSizeError (ValueError for an
    unknown compression; zstandard's and lz4's own errors for bytes that do not decompress)."""
    if claimed > MAX_CHUNK_BYTES:
        raise ChunkSizeError(f"claims {claimed} bytes decompressed, more than the {MAX_CHUNK_BYTES} read")
    if compression == "":
        records = data
    elif compression == "zstd":
        records = _zstd(data, claimed + 1)
    elif compression == "lz4":
        records = _lz4(data, claimed + 1)
    else:
        raise ValueError(f"unsupported chunk compression {compression!r}")
    if len(records) > claimed:
        raise ChunkSizeError(f"decompresses to more than the {claimed} bytes it claims")
    return records


def _zstd(data: bytes, limit: int) -> bytes:
    """At most `limit` bytes of the zstd frame `data`, read by streaming (never the frame's own content size)."""
    import zstandard

    with zstandard.ZstdDecompressor().stream_reader(io.BytesIO(data)) as reader:
        parts, size = [], 0
        while size < limit:
            part = reader.read(limit - size)
            if not part:
                break
            parts.append(part)
            size += len(part)
    return b"".join(parts)


def _lz4(data: bytes, limit: int) -> bytes:
    """At most `limit` bytes of the lz4 frame `data`."""
    import lz4.frame

    return lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=limit)
