"""Checkpoints: safetensors files with JSON metadata, written atomically.

Two kinds share one format:
- a *policy* file (`actor.safetensors`): the actor weights and everything policy_node
  needs to run it (architecture, dimensions, action bounds, env id: a gymnasium id, or a task
  file's absolute path and the digest of the task it was trained on);
- a *training* file (`checkpoint.safetensors`): all networks, target networks and
  optimiser states, for `--resume`.

safetensors holds raw tensors and a JSON header only, so loading never unpickles,
and a torch pickle or zip handed to the loader is refused by name.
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
from ddpg_ros.ddpg.config import DDPGConfig
from ddpg_ros.errors import UserInputError

FORMAT_VERSION = 1
POLICY_KIND = "ddpg_ros.policy"
TRAINING_KIND = "ddpg_ros.training"
_META_KEY = "ddpg_ros"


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
        }

    @classmethod
    def from_dict(cls, d: dict) -> "PolicyMeta":
        try:
            meta = cls(
                env_id=str(d["env_id"]), obs_dim=int(d["obs_dim"]), act_dim=int(d["act_dim"]),
                action_low=[float(x) for x in d["action_low"]],
                action_high=[float(x) for x in d["action_high"]],
                config=DDPGConfig.from_dict(d["config"]),
                step=int(d.get("step", 0)), policy_version=int(d.get("policy_version", 0)),
                eval_return=float(d["eval_return"]) if d.get("eval_return") is not None else None,
                task_digest=str(d.get("task_digest", "")),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f"checkpoint metadata is incomplete or malformed: {exc!r}") from exc
        if len(meta.action_low) != meta.act_dim or len(meta.action_high) != meta.act_dim:
            raise CheckpointError(f"action bounds do not have act_dim={meta.act_dim} entries")
        return meta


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


def _read(path: Path, kind: str) -> tuple[dict[str, torch.Tensor], dict]:
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise CheckpointError(f"cannot read checkpoint {path}: {exc.strerror}") from exc
    return _parse(data, str(path), kind)


def _parse(data: bytes, source: str, kind: str) -> tuple[dict[str, torch.Tensor], dict]:
    """The tensors and metadata of a checkpoint's bytes; `source` names them in errors (a file, a topic)."""
    if _is_pickle(data):
        raise CheckpointError(
            f"{source} is a pickle/torch.save file; ddpg_ros refuses to unpickle checkpoints "
            "(code in a pickle runs on load). Export it as safetensors."
        )
    try:
        tensors = load_bytes(data)
        header_len = int.from_bytes(data[:8], "little")
        header = json.loads(data[8:8 + header_len])
        meta = json.loads(header["__metadata__"][_META_KEY])
    except (SafetensorError, ValueError, KeyError, TypeError, UnicodeDecodeError) as exc:
        raise CheckpointError(
            f"{source} is not a valid ddpg_ros checkpoint (truncated or corrupt safetensors: {exc})"
        ) from exc
    if meta.get("kind") != kind:
        raise CheckpointError(f"{source} holds a {meta.get('kind')!r} checkpoint, expected {kind!r}")
    if meta.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"{source} has format version {meta.get('format_version')}, this ddpg_ros reads {FORMAT_VERSION}"
        )
    return tensors, meta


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


def load_policy(path: Path):
    """(actor in eval mode, PolicyMeta) from a policy file, or CheckpointError."""
    return _policy(*_read(path, POLICY_KIND), str(path))


def load_policy_bytes(data: bytes, source: str):
    """(actor in eval mode, PolicyMeta) from a policy file's bytes, checked as load_policy checks a
    file (pickles refused by name), with no file written; `source` names them in errors."""
    return _policy(*_parse(data, source, POLICY_KIND), source)


def _policy(tensors: dict[str, torch.Tensor], raw: dict, source: str):
    from ddpg_ros.ddpg.networks import Actor

    meta = PolicyMeta.from_dict(raw)
    actor = Actor(meta.input_dim, meta.act_dim, meta.config.network)
    _load_module(actor, tensors, "actor.", source)
    return actor.eval(), meta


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
    tensors, raw = _read(path, TRAINING_KIND)
    meta = PolicyMeta.from_dict(raw)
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
