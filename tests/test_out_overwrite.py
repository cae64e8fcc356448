"""`--out` that already holds a run: refused without --overwrite (the run left as it was),
replaced with it (the new run's files alone, no row of the old curve kept), for `trainer gym`
and `trainer bags`."""

from __future__ import annotations

import csv
import json
from pathlib import Path

from helpers.bags_support import reacher_bag

GYM = ["gym", "--env", "Pendulum-v1", "--steps", "300", "--eval-every", "150", "--eval-episodes", "1",
       "--learning-starts", "100", "--hidden", "16", "--batch-size", "16", "--threads", "1", "--no-progress"]
RUN_FILES = ("actor.safetensors", "checkpoint.safetensors", "summary.json", "learning_curve.csv")


def _contents(out: Path) -> dict[str, bytes]:
    return {name: (out / name).read_bytes() for name in RUN_FILES if (out / name).exists()}


def _check_refused_then_replaced(trainer, command: list[str], out: Path, first: str, second: str) -> dict:
    """Run `command` with --seed `first`, again with `second` without and then with --overwrite;
    the summary of the replacing run."""
    assert trainer(*command, "--seed", first).returncode == 0
    before = _contents(out)
    assert {"actor.safetensors", "summary.json"} <= before.keys()
    refused = trainer(*command, "--seed", second)
    assert refused.returncode == 2
    assert refused.stderr.startswith(f"trainer: error: --out {out} already holds a run (") and \
        refused.stderr.endswith("pass --overwrite, --resume, or another --out\n")
    assert _contents(out) == before
    replaced = trainer(*command, "--seed", second, "--overwrite")
    assert replaced.returncode == 0, replaced.stderr
    after = _contents(out)
    assert after.keys() == before.keys() and all(after[name] != before[name] for name in before)
    return json.loads((out / "summary.json").read_text())


def test_trainer_gym_overwrite(tmp_path, trainer):
    out = tmp_path / "run"
    summary = _check_refused_then_replaced(trainer, [*GYM, "--out", str(out)], out, "1", "2")
    assert summary["seed"] == 2
    with (out / "learning_curve.csv").open(newline="") as f:
        assert [int(row["step"]) for row in csv.DictReader(f)] == [150, 300]


def test_trainer_bags_overwrite(tmp_path, trainer):
    out = tmp_path / "run"
    command = ["bags", str(reacher_bag(tmp_path / "bag")), "--env", "Reacher-v5", "--updates", "40",
               "--log-every", "20", "--batch-size", "16", "--hidden", "16", "--threads", "1", "--no-progress",
               "--out", str(out)]
    summary = _check_refused_then_replaced(trainer, command, out, "1", "2")
    assert summary["seed"] == 2
