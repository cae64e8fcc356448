"""Whose actors policy_node takes from actor_topic (no rclpy): the keys of `trusted_keys`, and the
newest version taken from each, kept in `actor_state` across restarts.

With trusted_keys set, a message is taken only when one of those keys signed its fields
(ddpg_ros.signing.verify: unsigned, another key and a bad signature are each refused with their
reason) and its version is above the newest one taken from that key, so an older signed actor
replayed, or the same one again, is refused. `actor_state` keeps those versions as JSON

    {"format": "ddpg_ros-actor-state-v1", "newest": {"<key_id>": <version>, ...}}

written whole (ddpg_ros.atomic) before the actor it records is used. A file that holds no such
state (corrupt, hostile, not a regular file) stops the node at start with its reason, as a bad
parameter does: starting afresh would take every older actor again. With trusted_keys empty
every actor is taken, from anyone on the domain, as before keys existed.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

from ddpg_ros.atomic import atomic_write_text
from ddpg_ros.errors import ConfigError
from ddpg_ros.signing import KEY_ID_DIGITS, load_trusted_keys, verify
from ddpg_ros.user_files import read_json_file, user_path

STATE_FORMAT = "ddpg_ros-actor-state-v1"
MAX_STATE_BYTES = 64 * 1024  # about 40 bytes per key: a fleet's few keys, far from what /dev/zero would give
MAX_VERSION = 2 ** 64 - 1    # Policy.version is a uint64
KEY_ID = re.compile(f"[0-9a-f]{{{KEY_ID_DIGITS}}}")


class ActorRefused(ValueError):
    """An actor message refused by a check of policy_node's own (its size, its sha256, its version, an
    actor_state that cannot be written); the message says why."""


class ActorTrust:
    """`trusted` keys by key id (none: every actor is taken, unsigned too); `newest`: the newest
    version taken from each key, kept in `state_path` (None: in memory only)."""

    def __init__(self, trusted: dict[str, Ed25519PublicKey], state_path: Path | None = None,
                 newest: dict[str, int] | None = None):
        self.trusted, self.state_path = trusted, state_path
        self.newest = dict(newest or {})

    @property
    def signed_only(self) -> bool:
        return bool(self.trusted)

    def signer(self, msg) -> str:
        """The key id that signed `msg` (a Policy message), one of the trusted; "" with no trusted
        keys (nothing is checked). SignatureRefused says why it is refused."""
        if not self.signed_only:
            return ""
        verify(self.trusted, msg.key_id, bytes(msg.signature), msg.version, msg.env_id, msg.sha256)
        return msg.key_id

    def check_version(self, key_id: str, version: int) -> None:
        """ActorRefused when `key_id` already gave `version` or a newer one."""
        newest = self.newest.get(key_id) if self.signed_only else None
        if newest is not None and version <= newest:
            raise ActorRefused(f"version {version} is not newer than version {newest}, the newest taken from key "
                               f"{key_id}: an older actor, or one replayed")

    def record(self, key_id: str, version: int) -> None:
        """`version` of `key_id` is the newest taken: in actor_state first (ActorRefused if it cannot
        be written, and nothing changes), then here."""
        if not self.signed_only:
            return
        newest = {**self.newest, key_id: version}
        if self.state_path is not None:
            try:
                atomic_write_text(self.state_path, _state_text(newest))
            except OSError as exc:
                raise ActorRefused(f"actor_state {str(self.state_path)!r} cannot be written "
                                   f"({(exc.strerror or str(exc)).lower()}): an actor is taken only once its "
                                   f"version is kept") from None
        self.newest = newest

    def described(self) -> str:
        """Which actors are taken, in words (policy_node's start line)."""
        if not self.signed_only:
            return "from anyone on the domain (no trusted_keys)"
        kept = f"; the newest version of each kept in {self.state_path}" if self.state_path else ""
        return f"signed by key {', '.join(sorted(self.trusted))}, each newer than the last taken of its key{kept}"


def _state_text(newest: dict[str, int]) -> str:
    return json.dumps({"format": STATE_FORMAT, "newest": dict(sorted(newest.items()))}, indent=2) + "\n"


def load_state(path: Path) -> dict[str, int]:
    """The newest version of each key in the actor_state file at `path`; {} where none exists yet
    (and an empty state is written, so a path that cannot be written fails now, not at the first
    actor). ConfigError says why a file cannot be used (UserFileError: no readable JSON file)."""
    if not path.exists() and not path.is_symlink():
        try:
            atomic_write_text(path, _state_text({}))
        except OSError as exc:
            raise ConfigError(f"actor_state {str(path)!r}: cannot write it: {(exc.strerror or str(exc)).lower()}") \
                from None
        return {}
    return _newest_of(read_json_file(path, "actor_state", MAX_STATE_BYTES), path)


def _newest_of(state, path: Path) -> dict[str, int]:
    """The versions of a parsed actor_state, each key id and version checked."""
    where = f"actor_state {str(path)!r}"
    if not isinstance(state, dict) or state.get("format") != STATE_FORMAT or not isinstance(state.get("newest"), dict):
        raise ConfigError(f"{where}: not a policy_node actor state (a JSON object with format {STATE_FORMAT!r} "
                          f"and a 'newest' object of key id: version); move it away to start afresh")
    newest = state["newest"]
    for key_id, version in newest.items():
        if not KEY_ID.fullmatch(key_id):
            raise ConfigError(f"{where}: {key_id[:40]!r} is no key id ({KEY_ID_DIGITS} hex digits)")
        if isinstance(version, bool) or not isinstance(version, int) or not 0 <= version <= MAX_VERSION:
            raise ConfigError(f"{where}: key {key_id}'s version {str(version)[:40]!r} is no uint64")
    return dict(newest)


def trust_from_parameters(trusted_keys: list[str] | None, actor_state: str) -> ActorTrust:
    """The ActorTrust of the parameters trusted_keys and actor_state; KeyFileError for a key that
    cannot be used, ConfigError for a state file that cannot."""
    trusted = load_trusted_keys(list(trusted_keys or []))
    if not actor_state:
        return ActorTrust(trusted)
    if not trusted:
        raise ConfigError("actor_state keeps the newest version taken from each trusted key: set trusted_keys too")
    path = user_path(actor_state, "actor_state")
    return ActorTrust(trusted, path, load_state(path))
