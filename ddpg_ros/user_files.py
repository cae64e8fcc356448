"""Paths and files a user, or anyone who can set a node's parameters, names (no rclpy, no torch).

A parameter set over the network can name `/dev/zero` (read forever), a FIFO (a read that never
returns), a directory, or `~nouser/x` (pathlib raises RuntimeError): each is refused here with
its reason, as a UserInputError, before anything is read, and a file is read only up to a limit.
"""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import yaml

from ddpg_ros.errors import UserInputError


MAX_TEXT_FILE_BYTES = 1 << 20  # a task or interface file is a few kB; 1 MiB is far from what /dev/zero gives


class UserFileError(UserInputError):
    """A path that names no readable regular file of a sensible size."""


def user_path(text: str | os.PathLike[str], what: str) -> Path:
    """`text` as a path with `~` expanded; UserFileError for a `~user` that does not exist."""
    try:
        return Path(text).expanduser()
    except RuntimeError:  # "Could not determine home directory."
        raise UserFileError(f"{what} {str(text)!r}: no such user's home folder") from None


def read_regular_file(path: str | os.PathLike[str], what: str, max_bytes: int) -> bytes:
    """The bytes of the regular file at `path` (at most `max_bytes`); UserFileError otherwise.

    Opened without blocking (a FIFO with no writer would block open() itself), then checked on
    the open descriptor, so what is read is what was checked."""
    path = user_path(path, what)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as exc:
        raise UserFileError(f"{what} {str(path)!r}: {exc.strerror.lower()}") from None
    info = os.fstat(fd)
    if not stat.S_ISREG(info.st_mode):
        os.close(fd)
        raise UserFileError(f"{what} {str(path)!r}: not a regular file ({_kind(info.st_mode)})")
    with os.fdopen(fd, "rb") as f:
        if info.st_size > max_bytes:
            raise UserFileError(f"{what} {str(path)!r}: {info.st_size} bytes, more than the {max_bytes} allowed")
        try:
            data = f.read(max_bytes + 1)
        except OSError as exc:
            raise UserFileError(f"{what} {str(path)!r}: cannot read it: {exc.strerror.lower()}") from None
    if len(data) > max_bytes:  # grew since fstat
        raise UserFileError(f"{what} {str(path)!r}: more than the {max_bytes} bytes allowed")
    return data


def read_yaml_file(path: str | os.PathLike[str], what: str):
    """The YAML document in the regular file at `path` (a task or interface file: at most
    MAX_TEXT_FILE_BYTES); UserFileError for a file that is none, or text that is not YAML."""
    text = read_regular_file(path, what, MAX_TEXT_FILE_BYTES).decode("utf-8", "replace")
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:  # its lines point at the place: kept, on one line
        raise UserFileError(f"{what} {path}: not YAML: {' '.join(str(exc).split())}") from None


def read_json_file(path: str | os.PathLike[str], what: str, max_bytes: int):
    """The JSON document in the regular file at `path` (at most `max_bytes`); UserFileError for a
    file that is none, or text that is not JSON (state files: policy_node's actor_state, a
    learner's version count)."""
    data = read_regular_file(path, what, max_bytes)
    try:
        return json.loads(data.decode("utf-8"))
    except (ValueError, RecursionError) as exc:  # UnicodeDecodeError and JSONDecodeError are ValueErrors
        raise UserFileError(f"{what} {str(path)!r}: not JSON ({exc})") from None


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a file"
