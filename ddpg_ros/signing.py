"""Signed actors: Ed25519 keys, the bytes a ddpg_ros_msgs/Policy signature covers, and the checks
(no rclpy, no torch; the `cryptography` package).

These ROS wheels have no DDS-Security, so any host on the domain can publish an actor; a sha256
the sender supplies proves only that the bytes arrived whole. The learner signs each actor with
its private key (`trainer keys` makes one), policy_node takes actors signed by the keys it
trusts (`trusted_keys`). The signature covers

    b"ddpg_ros-policy-v1\\x00" + key_id + b"\\x00" + version (8 bytes, big-endian)
    + env_id + b"\\x00" + bytes.fromhex(sha256)

(strings as UTF-8), so neither the version, the env nor the data can be changed or swapped
between messages without it failing. `key_id` is the first 16 hex digits of the sha256 of the
raw 32-byte public key: a name for the key, not a secret. docs/fleet.md documents the same.
"""

from __future__ import annotations

import hashlib
import os
import string
from dataclasses import dataclass
from pathlib import Path

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from ddpg_ros.errors import UserInputError
from ddpg_ros.user_files import UserFileError, read_regular_file, user_path

DOMAIN = b"ddpg_ros-policy-v1\x00"  # what the signature is for: no other message signed by the key verifies as one
KEY_ID_DIGITS = 16
SIGNATURE_BYTES = 64
MAX_KEY_FILE_BYTES = 64 * 1024  # a PEM key is under 200 bytes; a path to /dev/zero must not be read to its end


class KeyFileError(UserInputError):
    """A key file that cannot be read or is no Ed25519 key of the kind wanted."""


class SignatureRefused(ValueError):
    """An actor whose signature does not show that a trusted key signed it; the message says why."""


def key_id_of(public_key: Ed25519PublicKey) -> str:
    raw = public_key.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
    return hashlib.sha256(raw).hexdigest()[:KEY_ID_DIGITS]


def signed_bytes(key_id: str, version: int, env_id: str, sha256: str) -> bytes:
    """What a Policy message's signature covers (ValueError for a version outside uint64 or a
    sha256 that is not hex)."""
    return (DOMAIN + key_id.encode() + b"\x00" + int(version).to_bytes(8, "big")
            + env_id.encode() + b"\x00" + bytes.fromhex(sha256))


@dataclass(frozen=True)
class SigningKey:
    """A learner's private key and the id its signatures carry."""

    private_key: Ed25519PrivateKey
    key_id: str
    path: Path | None = None  # the NAME.key it was read from

    def sign(self, version: int, env_id: str, sha256: str) -> bytes:
        return self.private_key.sign(signed_bytes(self.key_id, version, env_id, sha256))


def verify(trusted: dict[str, Ed25519PublicKey], key_id: str, signature: bytes, version: int, env_id: str,
           sha256: str) -> None:
    """Nothing if the key `key_id`, one of `trusted`, signed these fields; SignatureRefused otherwise."""
    if not key_id and not signature:
        raise SignatureRefused("unsigned, and trusted_keys is set: only signed actors are taken")
    public_key = trusted.get(key_id)
    if public_key is None:
        shown = key_id if _printable(key_id) else repr(key_id[:40])
        raise SignatureRefused(f"signed by key {shown}, which is not one of trusted_keys ({', '.join(sorted(trusted))})")
    if len(signature) != SIGNATURE_BYTES:
        raise SignatureRefused(f"its signature has {len(signature)} bytes, an Ed25519 one {SIGNATURE_BYTES}")
    try:
        public_key.verify(bytes(signature), signed_bytes(key_id, version, env_id, sha256))
    except (InvalidSignature, ValueError, OverflowError):
        raise SignatureRefused(f"bad signature for key {key_id}: the actor is not the one that key signed") from None


def _printable(text: str) -> bool:
    return len(text) <= 64 and all(c in string.ascii_letters + string.digits for c in text)


def generate_keys(out_dir: Path, name: str) -> tuple[Path, Path]:
    """`out_dir`/NAME.key (PKCS8 PEM, mode 0600) and NAME.pub (SubjectPublicKeyInfo PEM), a new
    pair; KeyFileError where either exists (a key is never overwritten: the robots trust the old one)."""
    if not name or "/" in name or name.startswith("."):
        raise KeyFileError(f"--name {name!r}: a file name, without '/' and not starting with '.'")
    out_dir = user_path(out_dir, "--out")
    out_dir.mkdir(parents=True, exist_ok=True)
    key_path, pub_path = out_dir / f"{name}.key", out_dir / f"{name}.pub"
    for path in (key_path, pub_path):
        if path.exists() or path.is_symlink():
            raise KeyFileError(f"{path} exists; not overwriting a key (choose another --name or --out)")
    private_key = Ed25519PrivateKey.generate()
    _write_new(key_path, private_key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                                  serialization.NoEncryption()), 0o600)
    _write_new(pub_path, private_key.public_key().public_bytes(serialization.Encoding.PEM,
                                                              serialization.PublicFormat.SubjectPublicKeyInfo), 0o644)
    return key_path, pub_path


def _write_new(path: Path, data: bytes, mode: int) -> None:
    """`data` into a file that did not exist, created with `mode` (O_EXCL: never a link's target)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, mode)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.chmod(path, mode)  # the umask may have taken bits from `mode`; the private key stays 0600 either way


def _read_pem(path: str | os.PathLike[str], what: str) -> bytes:
    try:
        return read_regular_file(path, what, MAX_KEY_FILE_BYTES)
    except UserFileError as exc:
        raise KeyFileError(str(exc)) from None


def load_signing_key(path: str | os.PathLike[str]) -> SigningKey:
    """The private key `trainer keys` wrote (NAME.key); KeyFileError says why one cannot be used."""
    data = _read_pem(path, "signing key")
    try:
        key = serialization.load_pem_private_key(data, password=None)
    except (ValueError, TypeError) as exc:
        raise KeyFileError(f"signing key {str(path)!r}: not an unencrypted PEM private key ({exc})") from None
    if not isinstance(key, Ed25519PrivateKey):
        raise KeyFileError(f"signing key {str(path)!r}: a {type(key).__name__}, not an Ed25519 key")
    return SigningKey(key, key_id_of(key.public_key()), Path(path))


def load_public_key(path: str | os.PathLike[str]) -> Ed25519PublicKey:
    """A NAME.pub file (SubjectPublicKeyInfo PEM); KeyFileError says why one cannot be used."""
    data = _read_pem(path, "trusted key")
    try:
        key = serialization.load_pem_public_key(data)
    except (ValueError, TypeError) as exc:
        raise KeyFileError(f"trusted key {str(path)!r}: not a PEM public key ({exc})") from None
    if not isinstance(key, Ed25519PublicKey):
        raise KeyFileError(f"trusted key {str(path)!r}: a {type(key).__name__}, not an Ed25519 key")
    return key


def load_trusted_keys(paths: list[str]) -> dict[str, Ed25519PublicKey]:
    """The public keys at `paths` by key id (an empty list: none)."""
    return {key_id_of(key): key for key in (load_public_key(path) for path in paths)}
