"""Files that readers see whole or not at all (no torch, no rclpy: every layer writes with it).

policy_node reloads `actor.safetensors` while the trainer rewrites it, the latency tool reads
the nodes' statistics as they exit, and `ros2 bag info` reads metadata.yaml while the recorder
updates it. Each writes a temporary file in the same folder, fsyncs it and renames it over the
old one, then fsyncs the folder: after a crash (or a SIGKILL) the name holds the old content or
the new, never a prefix of either. The file's mode is what open() gives a new file: 0666 less
the umask (0644 under umask 022, 0640 under 027).
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path


def _create_beside(path: Path) -> tuple[int, Path]:
    """A new temporary file in `path`'s folder, open for writing, mode 0666 less the umask as
    open() makes it. (tempfile.mkstemp makes 0600 whatever the umask, and the rename kept it: a
    policy_node run by another account of the group could not read the actor it was given.)"""
    while True:
        tmp = path.parent / f".{path.name}.{secrets.token_hex(4)}.tmp"
        try:  # O_EXCL: never another's file, nor a link's target
            return os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o666), tmp
        except FileExistsError:  # a name taken (1 in 4e9 per try): draw another
            continue


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write `data` to `path` so that readers see the old file or the new one, never half."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _create_beside(path)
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
