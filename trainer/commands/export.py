"""the actor as an ONNX graph (actions in env units), checked with onnxruntime

`trainer export ACTOR --onnx FILE`; the graph, and the check made before it is written, are
trainer/export.py's.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from trainer.commands.options import Count
from trainer.export import export_onnx


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("checkpoint", type=Path, help="a policy file (actor.safetensors)")
    parser.add_argument("--onnx", type=Path, required=True, metavar="FILE", help="the .onnx file to write")
    parser.add_argument("--check-samples", type=int, action=Count, default=1000,
                        help="random observations to compare on")


def main(args: argparse.Namespace) -> int:
    result = export_onnx(args.checkpoint, args.onnx, samples=args.check_samples)
    print(f"wrote {result.path} ({result.size_bytes / 1e3:.0f} kB): observation in, action in env units out; "
          f"onnxruntime against torch over {result.samples} random observations: largest difference "
          f"{result.max_abs_difference:.2g}")
    return 0
