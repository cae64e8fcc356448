"""Files that readers see whole or not at all (no torch, no rclpy: every layer writes with it).

policy_node reloads `actor.safetensors` while the trainer rewrites it, the latency tool reads
the nodes' statistics as they exit, and `ros2 bag info` reads metadata.yaml while the recorder
updates it. Each writes a temporary file in the same folder, fsyncs it and renames it over the
old one, then fsyncs the folder: after a crash (or a SIGKILL) the name holds the old content or
the new, never a prefix of either.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write `data` to `path` so that readers see the old file or the new one, never half."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """`atomic_write_bytes` for text (UTF-8)."""
    atomic_write_bytes(path, text.encode("utf-8"))
