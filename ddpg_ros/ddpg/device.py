"""Where the learner computes: `--device auto | cpu | cuda` of `trainer gym` and `trainer bags`.

The networks, their optimisers and each replay sample live on the device; the replay storage,
acting in the env and every file written stay on the CPU (checkpoints and exported actors are CPU
tensors, so policy_node, which never sees a GPU, loads them as ever).
"""

from __future__ import annotations

import torch

from ddpg_ros.errors import UserInputError

DEVICES = ("auto", "cpu", "cuda")


def resolve_device(name: str) -> torch.device:
    """The torch device `name` asks for: auto is cuda where torch sees one, else the CPU."""
    if name not in DEVICES:
        raise UserInputError(f"--device {name!r}: give one of {', '.join(DEVICES)}")
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        build = f"CUDA {torch.version.cuda}" if torch.version.cuda else "a CPU-only build"
        raise UserInputError(f"--device cuda: torch {torch.__version__} ({build}) sees no CUDA device; "
                             "use --device cpu or auto")
    return torch.device(name)
