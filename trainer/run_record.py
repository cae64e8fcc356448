"""What a training run leaves for the person who looks at it afterwards, beside its checkpoints:
the best actor so far (Stable-Baselines3's EvalCallback `best_model`), TensorBoard scalars
under the tag names an SB3 user knows, and `summary.json` (what `trainer compare` reads).

`trainer gym` and `trainer bags` both keep one `RunRecord` and tell it each evaluation and
each batch of learning statistics.
"""

from __future__ import annotations

import dataclasses
import json
import math
import platform
import time
from importlib import metadata
from pathlib import Path

from ddpg_ros.atomic import atomic_write_text
from ddpg_ros.ddpg.checkpoint import CheckpointError, PolicyMeta, load_policy, save_policy
from ddpg_ros.run_files import BEST_FILE, SUMMARY_JSON

VERSIONED = ("ddpg_ros", "torch", "numpy", "gymnasium", "mujoco", "safetensors")


def package_versions() -> dict[str, str]:
    versions = {"python": platform.python_version()}
    for name in VERSIONED:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


class Scalars:
    """TensorBoard scalars (torch's SummaryWriter), or nothing without --tensorboard. Each run
    gets its own folder DIR/<run name>_<n>, as SB3's tb_log_name does, so runs logged to one
    DIR show side by side."""

    def __init__(self, log_dir: Path | None, run_name: str):
        self.writer, self.path = None, None
        if log_dir is None:
            return
        from torch.utils.tensorboard import SummaryWriter  # lazy: only --tensorboard needs tensorboard

        n = 1
        while (Path(log_dir) / f"{run_name}_{n}").exists():
            n += 1
        self.path = Path(log_dir) / f"{run_name}_{n}"
        self.writer = SummaryWriter(str(self.path))

    @property
    def enabled(self) -> bool:
        return self.writer is not None

    def add(self, step: int, values: dict[str, float | None]) -> None:
        if self.writer is None:
            return
        for tag, value in values.items():
            if value is not None and math.isfinite(value):
                self.writer.add_scalar(tag, float(value), step)
        self.writer.flush()  # a run stopped midway keeps its scalars so far

    def add_clip(self, tag: str, gif: bytes, width: int, height: int, step: int) -> None:
        """An animated GIF under `tag`, written as SummaryWriter.add_video writes one (an image
        summary whose bytes are a GIF, which TensorBoard's Images tab plays) without add_video's
        moviepy: torch's add_video needs moviepy.editor, which moviepy 2 removed, and moviepy 1
        (2020) is an sdist of its own dependencies."""
        if self.writer is None:
            return
        from tensorboard.compat.proto.summary_pb2 import Summary

        image = Summary.Image(height=height, width=width, colorspace=3, encoded_image_string=gif)
        self.writer._get_file_writer().add_summary(Summary(value=[Summary.Value(tag=tag, image=image)]), step)
        self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


@dataclasses.dataclass
class Best:
    """The highest noise-free evaluation mean so far, and when: the env step (trainer gym) or
    the update (trainer bags) it was evaluated at."""

    return_mean: float = -math.inf
    step: int | None = None


def best_so_far(out: Path) -> Best:
    """The best of a run being resumed, from its best_actor.safetensors itself: the file is what
    a later evaluation must beat, whatever a kill left in the other files."""
    try:
        _, meta = load_policy(Path(out) / BEST_FILE)
    except CheckpointError:
        return Best()
    return Best(meta.eval_return, meta.step) if meta.eval_return is not None else Best()


class RunRecord:
    def __init__(self, out: Path, command: str, env_id: str, seed: int, config, tensorboard: Path | None,
                 resumed_at: int | None = None, **described):
        """A run of `trainer <command>` (config: its DDPGConfig; `described`: what else the
        summary says the run is); resumed at step or update `resumed_at`, it goes on from the
        best its folder holds."""
        self.out = Path(out)
        self.best = best_so_far(self.out) if resumed_at is not None else Best()
        self.scalars = Scalars(tensorboard, self.out.resolve().name)
        self.summary = {"command": command, "env": env_id, "seed": seed, "preset": config.preset,
                        "algo": config.algo, "noise": config.noise, **described, "resumed_at": resumed_at,
                        "config": config.to_dict(), "versions": package_versions(),
                        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        self.final: dict | None = None

    def evaluated(self, step: int, return_mean: float, return_std: float, actor, meta: PolicyMeta) -> bool:
        """An evaluation of `actor` (described by `meta`) at `step`; True when it is the best so
        far, which is then written to best_actor.safetensors (atomically)."""
        self.final = {"return_mean": return_mean, "return_std": return_std, "step": step}
        self.scalars.add(step, {"eval/mean_reward": return_mean})
        improved = return_mean > self.best.return_mean
        if improved:
            self.best = Best(return_mean, step)
            save_policy(self.out / BEST_FILE, actor, dataclasses.replace(meta, eval_return=return_mean))
        return improved

    def write_summary(self, **progress) -> None:
        """summary.json as of now: the run's description, `progress` (steps, wall time, ...),
        the final (latest) and the best evaluation."""
        best = {"return_mean": self.best.return_mean, "step": self.best.step} if self.best.step is not None else None
        text = json.dumps({**self.summary, **progress, "final": self.final, "best": best}, indent=2)
        atomic_write_text(self.out / SUMMARY_JSON, text + "\n")

    def close(self) -> None:
        self.scalars.close()
