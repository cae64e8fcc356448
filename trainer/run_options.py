"""What a training run is asked to do: the options both trainers share (`RunOptions`), and each
command's own beside them (`GymRunOptions` for `trainer gym`, `BagsRunOptions` for `trainer bags`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from ddpg_ros.perturbation import TrainingPerturbation
from ddpg_ros.randomization import Randomization


@dataclass(kw_only=True)
class RunOptions:
    seed: int = 0
    eval_every: int = 0  # steps (gym) or updates (bags) between noise-free evaluations
    eval_episodes: int = 5
    progress: bool = True
    tensorboard: Path | None = None  # TensorBoard scalars into this folder
    perturbation: TrainingPerturbation = TrainingPerturbation()
    device: torch.device = torch.device("cpu")  # the learner's: networks, optimisers, each replay sample
    video: bool = False  # a clip of the first evaluation episode at each new best (trainer.video)


@dataclass(kw_only=True)
class GymRunOptions(RunOptions):
    steps: int  # total environment steps
    eval_every: int = 5000
    eval_episodes: int = 10
    randomization: Randomization | None = None  # drawn into the exploring env's model at each reset


@dataclass(kw_only=True)
class BagsRunOptions(RunOptions):
    """With bags, `perturbation` is only the observation noise: a delay or drop has to be in the
    recorded data (sim_node's inject_delay_ms / drop_rate), as it cannot be replayed into steps
    that already happened. `eval_every` 0: no evaluation."""

    updates: int
    export_every: int = 1000
    log_every: int = 500
    watch: bool = False
    poll_every_s: float = 1.0
    # At most this many updates per transition ingested (None: no limit). With --watch it
    # keeps a fast learner from overfitting the first few episodes while the loop records.
    max_updates_per_transition: float | None = None
    target_return: float | None = None  # stop once the evaluation mean reaches it
    time_limit_s: float | None = None
