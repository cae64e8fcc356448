"""Policy messages made in tests: actors sent to policy_node as a learner would, and the ones a
learner never sent, as any host on the DDS domain can make them (test_signed_actors,
test_fuzz_nodes, the intruder host of test_fleet_hosts)."""

from __future__ import annotations

import hashlib
import json

from ddpg_ros_msgs.msg import Policy as PolicyMessage

from ddpg_ros.signing import SigningKey


def message(data: bytes, version: int, key: SigningKey | None = None, env_id: str = "Pendulum-v1",
            sha256: str | None = None, key_id: str | None = None) -> PolicyMessage:
    """A Policy message of `data`, signed by `key` (None: unsigned), claiming `key_id` (default: the key's)."""
    msg = PolicyMessage(version=version, env_id=env_id, sha256=sha256 or hashlib.sha256(data).hexdigest())
    msg.data = data
    if key is not None:
        msg.key_id = key.key_id if key_id is None else key_id
        msg.signature = key.sign(version, env_id, msg.sha256)
    return msg


def copy(msg: PolicyMessage, **changes) -> PolicyMessage:
    """`msg` field for field, but `changes`."""
    fields = {name: getattr(msg, name) for name in ("version", "env_id", "sha256", "key_id")}
    copied = PolicyMessage(**{**fields, **{k: v for k, v in changes.items() if k in fields}})
    copied.data, copied.signature = changes.get("data", msg.data), changes.get("signature", msg.signature)
    return copied


def changed_weights(data: bytes) -> bytes:
    """Another actor of the same size: its last weight's bytes made NaN (the file's last 8 bytes)."""
    changed = bytearray(data)
    changed[-8:] = b"\x00\x00\x80\x7f" * 2
    return bytes(changed)


def policy_file(meta: object) -> bytes:
    """A safetensors file with no tensors and `meta` as its ddpg_ros metadata: what a crafted message holds."""
    header = json.dumps({"__metadata__": {"ddpg_ros": json.dumps(meta)}}).encode()
    return len(header).to_bytes(8, "little") + header


def crafted(real: bytes) -> list[bytes]:
    """Policy files of about 1 kB, each made to break the parser: an actor whose hidden layers are
    100000 wide (40 GB of weights), metadata that is a JSON list, and an obs_dim of Infinity."""
    length = int.from_bytes(real[:8], "little")
    meta = json.loads(json.loads(real[8:8 + length])["__metadata__"]["ddpg_ros"])
    wide = {**meta, "config": {**meta["config"], "network": {**meta["config"]["network"], "hidden": [100000, 100000]}}}
    return [policy_file(wide), policy_file([1, 2, 3]), policy_file({**meta, "obs_dim": float("inf")})]
