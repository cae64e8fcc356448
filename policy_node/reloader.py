"""Loading a new actor checkpoint without ever losing the one that runs (no rclpy).

`changed()` notices a changed file by (inode, size, mtime); checkpoints are written
atomically (a rename), so a changed inode means a complete new file. A file that fails
to load is remembered by its signature, so a broken file is reported once, not every
poll, and is retried as soon as it changes again.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from ddpg_ros.ddpg.checkpoint import CheckpointError
from ddpg_ros.ddpg.policy import Policy


def _signature(path: Path):
    try:
        st = os.stat(path)
    except OSError:
        return None
    return (st.st_ino, st.st_size, st.st_mtime_ns)


class Reloader:
    def __init__(self, path: Path):
        self.path = Path(path)
        self.loaded_signature = None
        self.failed_signature = None
        self.last_error = ""
        self.loads = 0
        self.failures = 0
        self.last_load_ms = 0.0

    def load(self, current: Policy | None = None) -> Policy:
        """A new Policy from the file, or CheckpointError (the caller keeps `current`)."""
        signature = _signature(self.path)
        t0 = time.perf_counter()
        try:
            policy = Policy.load(self.path)
            if current is not None:
                old, new = current.meta, policy.meta
                if (old.obs_dim, old.act_dim, old.input_dim) != (new.obs_dim, new.act_dim, new.input_dim):
                    raise CheckpointError(
                        f"{self.path}: new actor has obs_dim={new.obs_dim}, act_dim={new.act_dim}, "
                        f"input {new.input_dim}; the running one has obs_dim={old.obs_dim}, "
                        f"act_dim={old.act_dim}, input {old.input_dim}")
        except CheckpointError as exc:
            self.failures += 1
            self.failed_signature = signature
            self.last_error = str(exc)
            raise
        self.last_load_ms = (time.perf_counter() - t0) * 1e3
        self.loads += 1
        self.loaded_signature = signature
        self.failed_signature = None
        self.last_error = ""
        return policy

    def changed(self) -> bool:
        """True when the file differs from what was last loaded or last failed."""
        signature = _signature(self.path)
        return signature is not None and signature not in (self.loaded_signature, self.failed_signature)
