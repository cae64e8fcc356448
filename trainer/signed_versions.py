"""The newest version a learner's key has signed, kept beside the key, so that a new run with the
same key goes on above it. A robot keeps the newest version it took from each key (policy_node's
actor_state) and refuses any not newer: a second fleet run starting again at version 1 was
refused until it passed the first run's count ('version 1 is not newer than version 7', and 0
transitions learnt). With NAME.key, the file is NAME.versions.json,

    {"format": "ddpg_ros-signed-versions-v1", "key_id": "<key id>", "newest": <version>}

written whole (ddpg_ros.atomic) before each actor it counts is published.
"""

from __future__ import annotations

import json
from pathlib import Path

from ddpg_ros.atomic import atomic_write_text
from ddpg_ros.errors import OptionError
from ddpg_ros.user_files import UserFileError, read_json_file

FORMAT = "ddpg_ros-signed-versions-v1"
MAX_BYTES = 4096
MAX_VERSION = 2 ** 64 - 1  # Policy.version is a uint64


def versions_path(key_path: Path) -> Path:
    return key_path.with_name(key_path.stem + ".versions.json")


class SignedVersions:
    """The run's actor versions, renumbered to go on above the newest its key signed before."""

    def __init__(self, key_path: Path, key_id: str):
        """OptionError for a file that holds no such count (it is the user's to move away)."""
        self.path, self.key_id = versions_path(Path(key_path)), key_id
        self.offset: int | None = None  # set by the run's first actor
        if self.path.exists() or self.path.is_symlink():
            self.newest = self._read()
            return
        try:  # now, so that a folder it cannot be written in fails at the start, not at an export
            self.record(0)
        except OSError as exc:
            raise OptionError(f"--signing-key's version count {str(self.path)!r} cannot be written: "
                              f"{(exc.strerror or str(exc)).lower()}") from None

    def _read(self) -> int:
        where = f"--signing-key's version count {str(self.path)!r}"
        try:
            state = read_json_file(self.path, "version count", MAX_BYTES)
        except UserFileError as exc:  # "version count 'P': not JSON (...)", "...: not a regular file (a FIFO)"
            raise OptionError(f"--signing-key's {exc}") from None
        newest = state.get("newest") if isinstance(state, dict) and state.get("format") == FORMAT else None
        if isinstance(newest, bool) or not isinstance(newest, int) or not 0 <= newest <= MAX_VERSION:
            raise OptionError(f"{where}: not a version count (a JSON object with format {FORMAT!r} and a "
                              f"'newest' uint64); move it away to count afresh")
        if state.get("key_id") != self.key_id:
            raise OptionError(f"{where}: counts key {str(state.get('key_id'))[:40]!r}, not this key's "
                              f"{self.key_id}")
        return newest

    def renumbered(self, version: int) -> int:
        """The run's `version` (its own count of exports, 1 first, or further on after --resume)
        moved above every version signed before this run: the first by as much as it takes,
        the rest by as much, so they stay one apart."""
        if self.offset is None:
            self.offset = max(0, self.newest + 1 - version)
        return version + self.offset

    def record(self, version: int) -> None:
        """`version` is about to be published: kept first (OSError if it cannot be)."""
        atomic_write_text(self.path, json.dumps({"format": FORMAT, "key_id": self.key_id, "newest": version}) + "\n")
        self.newest = version
