"""Checkpoints: safetensors files with JSON metadata, written atomically.

Two kinds share one format:
- a *policy* file (`actor.safetensors`): the actor weights and everything policy_node
  needs to run it (architecture, dimensions, action bounds, env id: a gymnasium id, or a task
  file's absolute path and the digest of the task it was trained on);
- a *training* file (`checkpoint.safetensors`): all networks, target networks and
  optimiser states, for `--resume`.

safetensors holds raw tensors and a JSON header only, so loading never unpickles,
and a torch pickle or zip handed to the loader is refused by name.

A policy can come from anyone on the ROS domain (policy_node's actor_topic), so nothing is
built from its metadata before it is checked: a JSON object of the right fields and types with
finite numbers, a config `check_config` takes, sizes within ddpg_ros.ddpg.limits, and the
header's tensors (dtype and shape) equal to what that metadata builds, read before any tensor
is; finite weights. Every refusal is a CheckpointError with its reason on one line.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load as load_bytes
from safetensors.torch import save as save_bytes

from ddpg_ros.atomic import atomic_write_bytes
from ddpg_ros.ddpg.config import DDPGConfig, check_config
from ddpg_ros.ddpg.limits import (MAX_ACT_DIM, MAX_ACTOR_PARAMETERS, MAX_ENV_ID_CHARS, MAX_OBS_DIM, MAX_POLICY_BYTES,
                                  MAX_TRAINING_BYTES)
from ddpg_ros.ddpg.safetensors_header import mismatch, parse_json, read_header
from ddpg_ros.errors import ConfigError, UserInputError
from ddpg_ros.randomization import Randomization, RandomizeError, parse_randomize
from ddpg_ros.user_files import UserFileError, read_regular_file, user_path

FORMAT_VERSION = 1
POLICY_KIND = "ddpg_ros.policy"
TRAINING_KIND = "ddpg_ros.training"
_META_KEY = "ddpg_ros"
_MAX_COUNT = 2**63 - 1  # step and policy_version: a Policy message's version is an int64
_DTYPE_NAMES = {torch.float32: "F32", torch.int64: "I64"}  # what an actor's state holds, as safetensors names them


class CheckpointError(UserInputError):
    """A checkpoint that cannot be used; the message says why."""


@dataclass(frozen=True)
class PolicyMeta:
    env_id: str
    obs_dim: int
    act_dim: int
    action_low: list[float]
    action_high: list[float]
    config: DDPGConfig
    step: int = 0
    policy_version: int = 0
    eval_return: float | None = None  # the noise-free evaluation mean it was kept for (best_actor)
    task_digest: str = ""  # a task file's (ddpg_ros.task): sha256 of the task, model and reward as trained
    randomize: Randomization | None = None  # the randomize section its exploring env drew from (None: nominal)

    @property
    def input_dim(self) -> int:
        """What the actor takes: the observation, and the last action where the config says so."""
        return self.obs_dim + (self.act_dim if self.config.last_action_in_observation else 0)

    def to_dict(self) -> dict:
        return {
            "env_id": self.env_id, "obs_dim": self.obs_dim, "act_dim": self.act_dim,
            "action_low": list(self.action_low), "action_high": list(self.action_high),
            "config": self.config.to_dict(), "step": self.step, "policy_version": self.policy_version,
            **({"eval_return": self.eval_return} if self.eval_return is not None else {}),
            **({"task_digest": self.task_digest} if self.task_digest else {}),
            **({"randomize": self.randomize.to_dict()} if self.randomize is not None else {}),
        }

    @classmethod
    def from_dict(cls, d) -> "PolicyMeta":
        """The metadata `to_dict` gave, checked field by field before anything is built from it;
        CheckpointError names the first field missing, of another type, not finite or beyond its limit."""
        if not isinstance(d, dict):
            raise CheckpointError(f"checkpoint metadata is malformed: a JSON {type(d).__name__}, not an object")
        try:
            act_dim = _whole(d, "act_dim", 1, MAX_ACT_DIM)
            meta = cls(
                env_id=_env_id(d), obs_dim=_whole(d, "obs_dim", 1, MAX_OBS_DIM), act_dim=act_dim,
                action_low=_bounds(d, "action_low", act_dim), action_high=_bounds(d, "action_high", act_dim),
                config=DDPGConfig.from_dict(_field(d, "config")),
                step=_whole(d, "step", 0, _MAX_COUNT, 0), policy_version=_whole(d, "policy_version", 0, _MAX_COUNT, 0),
                eval_return=_optional_number(d, "eval_return"), task_digest=_text(d, "task_digest", 128, ""),
                randomize=_randomize(d),
            )
            check_config(meta.config)
        except ConfigError as exc:
            raise CheckpointError(f"checkpoint metadata is malformed: {exc}") from None
        if not all(low <= high for low, high in zip(meta.action_low, meta.action_high)):
            raise CheckpointError("checkpoint metadata is malformed: an action_low above its action_high")
        return meta


def _field(d: dict, key: str, default=None):
    if key not in d and default is None:
        raise ConfigError(f"no {key!r} (incomplete)")
    return d.get(key, default)


def _whole(d: dict, key: str, low: int, high: int, default: int | None = None) -> int:
    value = _field(d, key, default)
    if type(value) is not int or not low <= value <= high:
        raise ConfigError(f"{key} must be an integer in [{low}, {high}], got {repr(value)[:60]}")
    return value


def _bounds(d: dict, key: str, act_dim: int) -> list[float]:
    values = _field(d, key)
    if not isinstance(values, list) or len(values) != act_dim:
        raise ConfigError(f"action bounds do not have act_dim={act_dim} entries ({key})")
    if not all(type(v) in (int, float) for v in values):  # parse_json already refused non-finite ones
        raise ConfigError(f"{key} must hold numbers, got {repr(values)[:60]}")
    return [float(v) for v in values]


def _optional_number(d: dict, key: str) -> float | None:
    value = d.get(key)
    if value is not None and type(value) not in (int, float):
        raise ConfigError(f"{key} must be a number, got {repr(value)[:60]}")
    return None if value is None else float(value)


def _text(d: dict, key: str, most_chars: int, default: str | None = None) -> str:
    value = _field(d, key, default)
    if not isinstance(value, str) or not 0 < len(value) <= most_chars and value != default:
        raise ConfigError(f"{key} must be a string of 1 to {most_chars} characters, got {repr(value)[:60]}")
    if not value.isprintable():  # a newline or NUL: a log line broken, an embedded null byte in a path
        raise ConfigError(f"{key} holds a control character: {value[:60]!r}")
    return value


def _randomize(d: dict) -> Randomization | None:
    """The randomize section, checked as a task file's is (it is a record: nothing is built from it)."""
    value = d.get("randomize")
    try:
        return None if value is None else parse_randomize(value)
    except RandomizeError as exc:
        raise ConfigError(str(exc)) from None


def _env_id(d: dict) -> str:
    """A gymnasium id or a task file's path; a `~user` there must have a home (or pathlib raises RuntimeError)."""
    env_id = _text(d, "env_id", MAX_ENV_ID_CHARS)
    try:
        user_path(env_id, "env id")
    except UserFileError as exc:
        raise ConfigError(str(exc)) from None
    return env_id


def _write(path: Path, tensors: dict[str, torch.Tensor], kind: str, meta: dict) -> None:
    header = {_META_KEY: json.dumps({"kind": kind, "format_version": FORMAT_VERSION, **meta})}
    tensors = {k: v.detach().contiguous().cpu() for k, v in tensors.items()}
    atomic_write_bytes(path, save_bytes(tensors, metadata=header))


def _is_pickle(data: bytes) -> bool:
    """A torch.save zip ("PK") or a bare pickle (protocol 2-5: 0x80 and the protocol byte).

    A safetensors file starts with its header length (8 bytes, little endian) and then the
    JSON header's "{": a header of 640 bytes also starts 0x80 0x02, which the "{" tells apart.
    """
    if data[:2] == b"PK":
        return True
    return data[:1] == b"\x80" and data[1:2] in (b"\x02", b"\x03", b"\x04", b"\x05") and data[8:9] != b"{"


def _read(path: Path | str, max_bytes: int) -> bytes:
    """A checkpoint file's bytes: a regular file of at most `max_bytes` (not /dev/zero, a FIFO, a
    folder or a `~user` with no home: ddpg_ros.user_files)."""
    try:
        return read_regular_file(path, "checkpoint", max_bytes)
    except UserFileError as exc:
        raise CheckpointError(f"cannot read {exc}") from None


def _parse(data: bytes, source: str, kind: str) -> tuple[dict, dict]:
    """The header's tensor entries and the ddpg_ros metadata of a checkpoint's bytes, no tensor
    loaded; `source` names them in errors (a file, a topic)."""
    if _is_pickle(data):
        raise CheckpointError(
            f"{source} is a pickle/torch.save file; ddpg_ros refuses to unpickle checkpoints "
            "(code in a pickle runs on load). Export it as safetensors."
        )
    try:
        entries, metadata = read_header(data)
        if not isinstance(metadata.get(_META_KEY), str):
            raise ValueError(f"no {_META_KEY!r} metadata")
        meta = parse_json(metadata[_META_KEY], "its metadata")
    except ValueError as exc:
        raise CheckpointError(f"{source} is not a valid ddpg_ros checkpoint (truncated or corrupt safetensors: "
                              f"{exc})") from None
    if not isinstance(meta, dict):
        raise CheckpointError(f"{source}: checkpoint metadata is malformed: a JSON {type(meta).__name__}, "
                              "not an object")
    if meta.get("kind") != kind:
        raise CheckpointError(f"{source} holds a {repr(meta.get('kind'))[:60]} checkpoint, expected {kind!r}")
    if meta.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{source} has format version {repr(meta.get('format_version'))[:60]}, "
                              f"this ddpg_ros reads {FORMAT_VERSION}")
    return entries, meta


def _tensors(data: bytes, source: str) -> dict[str, torch.Tensor]:
    """The tensors of a checkpoint whose header was checked: safetensors checks each byte range."""
    try:
        return load_bytes(data)
    except SafetensorError as exc:
        raise CheckpointError(f"{source} is not a valid ddpg_ros checkpoint (truncated or corrupt safetensors: "
                              f"{exc})") from None


def _meta(raw: dict, source: str) -> PolicyMeta:
    try:
        return PolicyMeta.from_dict(raw)
    except CheckpointError as exc:
        raise CheckpointError(f"{source}: {exc}") from None


def _load_module(module: torch.nn.Module, tensors: dict[str, torch.Tensor], prefix: str, path: Path | str) -> None:
    state = {k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)}
    expected = module.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    wrong = [f"{k}: file {tuple(state[k].shape)} vs model {tuple(v.shape)}"
             for k, v in expected.items() if k in state and state[k].shape != v.shape]
    if missing or unexpected or wrong:
        raise CheckpointError(
            f"{path}: tensors of '{prefix.rstrip('.')}' do not match the architecture in its metadata"
            f" (missing {missing[:3]}, unexpected {unexpected[:3]}, wrong shapes {wrong[:3]})"
        )
    module.load_state_dict(state)


def _flatten_optimizer(prefix: str, opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    sd = opt.state_dict()
    tensors = {}
    for pid, state in sd["state"].items():
        for name, value in state.items():
            tensors[f"{prefix}.{pid}.{name}"] = torch.as_tensor(value)
    return tensors, {"param_groups": sd["param_groups"]}


def _restore_optimizer(prefix: str, opt: torch.optim.Optimizer, tensors: dict, groups: list, path: Path) -> None:
    state: dict[int, dict[str, torch.Tensor]] = {}
    for key, value in tensors.items():
        if key.startswith(prefix + "."):
            pid, name = key[len(prefix) + 1:].split(".", 1)
            state.setdefault(int(pid), {})[name] = value
    try:
        opt.load_state_dict({"state": state, "param_groups": groups})
    except (ValueError, KeyError) as exc:
        raise CheckpointError(f"{path}: optimiser state '{prefix}' does not fit: {exc}") from exc


# --- policy files ---------------------------------------------------------------------
def save_policy(path: Path, actor: torch.nn.Module, meta: PolicyMeta) -> None:
    _write(path, {f"actor.{k}": v for k, v in actor.state_dict().items()}, POLICY_KIND, meta.to_dict())


def load_policy(path: Path | str, expected: tuple[int, int] | None = None):
    """(actor in eval mode, PolicyMeta) from a policy file (at most MAX_POLICY_BYTES), or
    CheckpointError; `expected` as load_policy_bytes takes it."""
    return load_policy_bytes(_read(path, MAX_POLICY_BYTES), str(path), expected)


def load_policy_bytes(data: bytes, source: str, expected: tuple[int, int] | None = None):
    """(actor in eval mode, PolicyMeta) from a policy file's bytes, with no file written; `source`
    names them in errors. `expected` = (obs_dim, act_dim): an actor of other sizes is refused
    before any tensor is built. Everything the module docstring lists is checked first."""
    entries, raw = _parse(data, source, POLICY_KIND)
    meta = _meta(raw, source)
    if expected is not None and (meta.obs_dim, meta.act_dim) != tuple(expected):
        raise CheckpointError(f"{source}: an actor for obs_dim={meta.obs_dim}, act_dim={meta.act_dim}; "
                              f"expected obs_dim={expected[0]}, act_dim={expected[1]}")
    blueprint = _actor_blueprint(meta, source)
    state = blueprint.state_dict()
    reason = mismatch(entries, {f"actor.{k}": (_DTYPE_NAMES[t.dtype], list(t.shape)) for k, t in state.items()})
    if reason:
        raise CheckpointError(f"{source}: tensors of 'actor' do not match the architecture in its metadata ({reason})")
    tensors = _tensors(data, source)
    _check_weights(tensors, source)
    # Memory for the blueprint's tensors, not initialised: the file's fill every one (_load_module
    # refuses a missing one). Initialising them first, to be overwritten, was half of a 2.3 ms load.
    actor = blueprint.to_empty(device="cpu")
    _load_module(actor, tensors, "actor.", source)
    return actor.eval(), meta


def _actor_blueprint(meta: PolicyMeta, source: str) -> torch.nn.Module:
    """The actor `meta` describes, built on torch's meta device (shapes and dtypes, no memory);
    CheckpointError when it holds more than MAX_ACTOR_PARAMETERS values."""
    from ddpg_ros.ddpg.networks import Actor

    with torch.device("meta"):
        blueprint = Actor(meta.input_dim, meta.act_dim, meta.config.network)
    size = sum(t.numel() for t in blueprint.state_dict().values())
    if size > MAX_ACTOR_PARAMETERS:
        raise CheckpointError(f"{source}: its metadata describes an actor of {size} values, more than the "
                              f"{MAX_ACTOR_PARAMETERS} a policy file holds")
    return blueprint


def _check_weights(tensors: dict[str, torch.Tensor], source: str) -> None:
    """CheckpointError for a weight that would make the actions NaN or infinite: one not finite, a
    batch-norm variance below 0 or an observation scale's std not above 0 (both divide)."""
    for name, tensor in tensors.items():
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            raise CheckpointError(f"{source}: tensor {name} holds NaN or infinite values")
        if name.endswith(".running_var") and bool((tensor < 0).any()):
            raise CheckpointError(f"{source}: tensor {name} holds a negative variance")
        if name.endswith("obs_scale.std") and not bool((tensor > 0).all()):
            raise CheckpointError(f"{source}: tensor {name} holds a standard deviation that is not above 0")


# --- training files -------------------------------------------------------------------
def save_training(path: Path, agent, meta: PolicyMeta, progress: dict) -> None:
    tensors: dict[str, torch.Tensor] = {}
    opt_meta = {}
    for name, module in agent.modules().items():
        tensors.update({f"{name}.{k}": v for k, v in module.state_dict().items()})
    for name, opt in agent.optimizers().items():
        opt_tensors, opt_meta[name] = _flatten_optimizer(name, opt)
        tensors.update(opt_tensors)
    extra = {"progress": progress, "optimizers": opt_meta, "noise_state": agent.noise.state_dict()}
    _write(path, tensors, TRAINING_KIND, {**meta.to_dict(), **extra})


def load_training(path: Path, device: torch.device = torch.device("cpu")):
    """(agent restored from the file onto `device`, PolicyMeta, progress dict), or CheckpointError."""
    from ddpg_ros.ddpg.agent import DDPGAgent

    path = Path(path)
    data = _read(path, MAX_TRAINING_BYTES)
    _, raw = _parse(data, str(path), TRAINING_KIND)
    meta = _meta(raw, str(path))
    _actor_blueprint(meta, str(path))  # the critic is about the actor's size: both bounded before either is built
    tensors = _tensors(data, str(path))
    agent = DDPGAgent(meta.input_dim, meta.act_dim, meta.config, device=device)
    for name, module in agent.modules().items():
        _load_module(module, tensors, f"{name}.", path)
    for name, opt in agent.optimizers().items():
        groups = raw.get("optimizers", {}).get(name, {}).get("param_groups")
        if groups is None:
            raise CheckpointError(f"{path}: optimiser '{name}' missing from the metadata")
        _restore_optimizer(name, opt, tensors, groups, path)
    # Files written before noise_state named the one value it holds today.
    legacy = {"sigma": raw["param_noise_sigma"]} if "param_noise_sigma" in raw else {}
    agent.noise.load_state_dict(raw.get("noise_state", legacy))
    agent.actor.eval()
    return agent, meta, dict(raw.get("progress", {}))
