"""`trainer export ACTOR --onnx FILE`: the actor as an ONNX graph a C++ controller can run.

The graph takes observations (float32, batch x obs_dim) and returns actions in the env's
units (batch x act_dim): the actor in eval mode (batch-norm statistics are constants of the
graph) followed by the mapping from [-1, 1] to the checkpoint's bounds, as policy_node does.
Before the file is written, onnxruntime runs it on random observations and its actions are
compared with the torch actor's; a graph that disagrees is not written.
"""

from __future__ import annotations

import io
import json
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ddpg_ros.atomic import atomic_write_bytes
from ddpg_ros.ddpg.checkpoint import PolicyMeta, load_policy
from ddpg_ros.errors import UserInputError

OPSET = 17
# float32 through the same operations in another order: differences of 1e-6 are rounding,
# 1e-4 would be a wrong graph (a missing layer or bound is off by far more).
TOLERANCE = 1e-4


class ExportError(UserInputError):
    """A graph onnxruntime cannot run, or one whose actions differ from the actor's."""


class EnvUnitsPolicy(nn.Module):
    """The actor, then [-1, 1] -> [low, high] (clamped first, as ActionScaler does)."""

    def __init__(self, actor: nn.Module, meta: PolicyMeta):
        super().__init__()
        self.actor = actor.eval()
        low = torch.tensor(meta.action_low, dtype=torch.float32)
        high = torch.tensor(meta.action_high, dtype=torch.float32)
        self.register_buffer("mid", (high + low) / 2)
        self.register_buffer("half_range", (high - low) / 2)
        # Eval mode for the whole module: torch.onnx.export restores the mode it found,
        # recursively, and a module left in training mode would put the actor back in it.
        self.eval()

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return self.mid + self.half_range * torch.clamp(self.actor(observation), -1.0, 1.0)


@dataclass
class ExportResult:
    path: Path
    max_abs_difference: float
    samples: int
    size_bytes: int


def onnx_bytes(policy: EnvUnitsPolicy, meta: PolicyMeta) -> bytes:
    import onnx  # lazy: `trainer --help` imports this module, and onnx is slow to load

    buffer = io.BytesIO()
    with warnings.catch_warnings():
        # torch's TorchScript exporter is deprecated for torch.export's, which needs onnxscript
        # and gives nothing more for a feed-forward network.
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(policy, (torch.zeros(1, meta.input_dim),), buffer, dynamo=False, opset_version=OPSET,
                          input_names=["observation"], output_names=["action"],
                          dynamic_axes={"observation": {0: "batch"}, "action": {0: "batch"}})
    model = onnx.load_from_string(buffer.getvalue())
    onnx.checker.check_model(model)
    description = {"env_id": meta.env_id, "obs_dim": meta.obs_dim, "act_dim": meta.act_dim,
                   "last_action_in_observation": meta.config.last_action_in_observation,
                   "action_low": meta.action_low, "action_high": meta.action_high, "step": meta.step}
    onnx.helper.set_model_props(model, {"ddpg_ros": json.dumps(description)})
    return model.SerializeToString()


def largest_difference(graph: bytes, policy: EnvUnitsPolicy, obs_dim: int, samples: int, seed: int) -> float:
    """Largest |onnxruntime - torch| over `samples` random observations (3 sigma wide)."""
    import onnxruntime  # lazy: as onnx above

    session = onnxruntime.InferenceSession(graph, providers=["CPUExecutionProvider"])
    observations = (np.random.default_rng(seed).standard_normal((samples, obs_dim)) * 3).astype(np.float32)
    (ours,) = session.run(["action"], {"observation": observations})
    with torch.inference_mode():
        reference = policy(torch.from_numpy(observations)).numpy()
    return float(np.abs(ours - reference).max())


def export_onnx(checkpoint: Path, out: Path, samples: int = 1000, seed: int = 0) -> ExportResult:
    actor, meta = load_policy(checkpoint)
    policy = EnvUnitsPolicy(actor, meta)
    graph = onnx_bytes(policy, meta)
    difference = largest_difference(graph, policy, meta.input_dim, samples, seed)
    if not difference <= TOLERANCE:
        raise ExportError(f"the ONNX graph's actions differ from the actor's by {difference:.3g} "
                          f"(at most {TOLERANCE:g} allowed); {out} not written")
    try:
        atomic_write_bytes(out, graph)
    except OSError as exc:
        raise ExportError(f"cannot write {out}: {exc.strerror}") from exc
    return ExportResult(Path(out), difference, samples, len(graph))
