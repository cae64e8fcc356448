"""The actor's forward pass for one observation at a time, off torch's dispatcher (no rclpy).

For a 17-256-256-6 MLP a torch call costs tens of microseconds of dispatch overhead; the
same arithmetic in numpy with `out=` buffers is about twice as fast and allocates nothing
per call. That keeps policy_node's p99 compute time low and is a few percent of every
training step.

The numpy actor reads the module's own parameter and statistics memory (numpy views, no
copies), so it follows every in-place change: optimiser steps, soft updates, batch-norm
statistics, `load_state_dict`, parameter noise. It computes the module's eval-mode output,
is checked against torch when it is built, and is not used where they disagree; then
`numpy_forward` falls back to torch.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ddpg_ros.ddpg.networks import ObservationScale


class NumpyActor:
    backend = "numpy"

    def __init__(self, ops, in_dim: int):
        self._ops = ops
        self._input = np.zeros(in_dim, dtype=np.float32)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """The actor's output for one observation, float64, a fresh array."""
        self._input[:] = obs
        x = self._input
        for op in self._ops:
            x = op(x)
        return x.astype(np.float64)

    @classmethod
    def compile(cls, actor: nn.Module, obs_dim: int) -> "NumpyActor | None":
        """The numpy twin of `actor`, or None if it has a layer or tensor we do not translate."""
        if not hasattr(actor, "body"):
            return None
        ops = []
        width = obs_dim
        for m in [actor.obs_scale, actor.input_norm, *actor.body]:
            op = _translate(m, width)
            if op is None:
                return None
            if isinstance(m, nn.Linear):
                width = m.out_features
            ops.append(op)
        compiled = cls(ops, obs_dim)
        return compiled if compiled._matches(actor, obs_dim) else None

    @torch.inference_mode()
    def _matches(self, actor: nn.Module, obs_dim: int) -> bool:
        probe = torch.randn(8, obs_dim, generator=torch.Generator().manual_seed(0)) * 3
        was_training = actor.training
        expected = actor.eval()(probe).numpy()
        actor.train(was_training)
        got = np.stack([self(x) for x in probe.numpy()])
        return bool(np.allclose(got, expected, atol=1e-5, rtol=1e-4))


class TorchActor:
    """The fallback: the module itself, in its current mode, on a reused input tensor (copied to
    the module's device where that is not the CPU: a learner on a GPU acts through it)."""

    backend = "torch"

    def __init__(self, actor: nn.Module, obs_dim: int):
        self.actor = actor
        self.device = next(actor.parameters()).device
        self._obs = torch.zeros((1, obs_dim), dtype=torch.float32)
        self._obs_view = self._obs.numpy()[0]

    @torch.inference_mode()
    def __call__(self, obs: np.ndarray) -> np.ndarray:
        self._obs_view[:] = obs
        return self.actor(self._obs.to(self.device))[0].cpu().numpy().astype(np.float64)


def numpy_forward(actor: nn.Module, obs_dim: int) -> NumpyActor | TorchActor:
    """`actor`'s forward pass for one observation, translated to numpy; torch where it does not
    translate exactly (the fastest exact one either way)."""
    return NumpyActor.compile(actor, obs_dim) or TorchActor(actor, obs_dim)


def _view(t: torch.Tensor) -> np.ndarray | None:
    # A view shares memory only for a CPU float32 tensor; anything else is not translated.
    if t.device.type != "cpu" or t.dtype != torch.float32:
        return None
    return t.detach().numpy()


def _observation_scale(m: ObservationScale, width: int):
    mean, std = _view(m.mean), _view(m.std)
    if mean is None or std is None:
        return None
    out = np.zeros(width, dtype=np.float32)

    def scale(x):
        np.subtract(x, mean, out=out)
        return np.divide(out, std, out=out)
    return scale


def _translate(m: nn.Module, width: int):
    """The numpy op of one layer of `width` inputs, or None where it is not translated."""
    if isinstance(m, nn.Identity):
        return lambda x: x
    if isinstance(m, nn.ReLU):
        return lambda x: np.maximum(x, 0.0, out=x)
    if isinstance(m, nn.Tanh):
        return lambda x: np.tanh(x, out=x)
    if isinstance(m, ObservationScale):
        return _observation_scale(m, width)
    if isinstance(m, nn.Linear):
        return _linear(m)
    if isinstance(m, nn.BatchNorm1d) and m.track_running_stats:
        return _batch_norm(m, width)
    if isinstance(m, nn.LayerNorm) and len(m.normalized_shape) == 1:
        return _layer_norm(m, width)
    return None


def _linear(m: nn.Linear):
    weight = _view(m.weight)
    bias = _view(m.bias) if m.bias is not None else np.zeros(m.out_features, np.float32)
    if weight is None or bias is None:
        return None
    out = np.zeros(m.out_features, dtype=np.float32)

    def linear(x):
        np.dot(weight, x, out=out)
        return np.add(out, bias, out=out)
    return linear


def _batch_norm(m: nn.BatchNorm1d, width: int):
    """Eval-mode batch norm: (x - running mean) / sqrt(running var + eps), then the affine map."""
    mean, var = _view(m.running_mean), _view(m.running_var)
    w = _view(m.weight) if m.affine else np.ones(width, np.float32)
    b = _view(m.bias) if m.affine else np.zeros(width, np.float32)
    if any(v is None for v in (mean, var, w, b)):
        return None
    eps = np.float32(m.eps)
    out = np.zeros(width, dtype=np.float32)
    std = np.zeros(width, dtype=np.float32)

    def batch_norm(x):
        np.add(var, eps, out=std)
        np.sqrt(std, out=std)
        np.subtract(x, mean, out=out)
        np.divide(out, std, out=out)
        np.multiply(out, w, out=out)
        return np.add(out, b, out=out)
    return batch_norm


def _layer_norm(m: nn.LayerNorm, width: int):
    w = _view(m.weight) if m.elementwise_affine else np.ones(width, np.float32)
    b = _view(m.bias) if m.elementwise_affine and m.bias is not None else np.zeros(width, np.float32)
    if w is None or b is None:
        return None
    eps = np.float32(m.eps)
    out = np.zeros(width, dtype=np.float32)

    def layer_norm(x):
        np.subtract(x, x.mean(), out=out)
        np.divide(out, np.sqrt(np.dot(out, out) / width + eps), out=out)
        np.multiply(out, w, out=out)
        return np.add(out, b, out=out)
    return layer_norm
