"""What a training run leaves for its user: the best actor kept, TensorBoard scalars read back
by tensorboard's own event reader, summary.json, and `trainer compare`."""

from __future__ import annotations

import csv
import json

import numpy as np
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from helpers.bags_support import reacher_bag
from ddpg_ros.ddpg.checkpoint import load_policy

SHORT = ["--env", "Pendulum-v1", "--eval-every", "300", "--eval-episodes", "2", "--learning-starts", "300",
         "--hidden", "32", "32", "--batch-size", "32", "--no-progress"]


def _curve(out) -> list[dict]:
    with (out / "learning_curve.csv").open() as f:
        return list(csv.DictReader(f))


def _scalars(log_dir) -> dict[str, list[tuple[int, float]]]:
    events = EventAccumulator(str(log_dir))
    events.Reload()
    return {tag: [(e.step, e.value) for e in events.Scalars(tag)] for tag in events.Tags()["scalars"]}


def test_gym_keeps_the_best_actor_and_its_return_across_a_resume(tmp_path, trainer):
    out = tmp_path / "run"
    assert trainer("gym", *SHORT, "--steps", "1500", "--out", str(out)).returncode == 0
    rows = _curve(out)
    returns = [float(r["eval_return_mean"]) for r in rows]
    best = int(np.argmax(returns))
    actor, meta = load_policy(out / "best_actor.safetensors")
    assert meta.eval_return == returns[best] and meta.step == int(rows[best]["step"]), (meta, returns)
    # Each row carries the best so far.
    assert [float(r["best_return_mean"]) for r in rows] == list(np.maximum.accumulate(returns))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["best"] == {"return_mean": returns[best], "step": int(rows[best]["step"])}
    assert summary["final"]["return_mean"] == returns[-1] and summary["steps"] == 1500
    assert summary["command"] == "gym" and summary["env"] == "Pendulum-v1" and summary["seed"] == 0
    assert summary["config"]["network"]["hidden"] == [32, 32] and summary["steps_per_s"] > 0
    assert {"python", "torch", "numpy", "gymnasium", "mujoco", "ddpg_ros"} <= set(summary["versions"])
    # trainer eval runs it as it runs any policy file.
    evaluated = trainer("eval", str(out / "best_actor.safetensors"), "--episodes", "1")
    assert evaluated.returncode == 0 and "Pendulum-v1: return" in evaluated.stdout

    # A resume keeps the best so far: a later evaluation replaces it only by beating it.
    kept = (out / "best_actor.safetensors").read_bytes()
    more = trainer("gym", *SHORT, "--steps", "2100", "--out", str(out), "--resume", str(out / "checkpoint.safetensors"))
    assert more.returncode == 0, more.stderr
    rows = _curve(out)
    returns = [float(r["eval_return_mean"]) for r in rows]
    assert len(rows) == 7
    _, meta = load_policy(out / "best_actor.safetensors")
    assert meta.eval_return == max(returns)
    if max(returns[5:]) <= max(returns[:5]):
        assert (out / "best_actor.safetensors").read_bytes() == kept
    assert json.loads((out / "summary.json").read_text())["best"]["return_mean"] == max(returns)


def test_tensorboard_scalars_are_the_runs_figures(tmp_path, trainer):
    out, tb = tmp_path / "run", tmp_path / "tb"
    assert trainer("gym", *SHORT, "--steps", "2000", "--eval-every", "500", "--out", str(out),
                   "--tensorboard", str(tb)).returncode == 0
    (log_dir,) = tb.iterdir()
    assert log_dir.name == "run_1"
    scalars = _scalars(log_dir)
    rows = _curve(out)
    assert scalars["eval/mean_reward"] == [(int(r["step"]), np.float32(r["eval_return_mean"])) for r in rows]
    assert [s for s, _ in scalars["time/fps"]] == [500, 1000, 1500, 2000]
    assert [s for s, _ in scalars["rollout/ep_rew_mean"]] == [500, 1000, 1500, 2000]
    for tag in ("train/critic_loss", "train/actor_loss", "train/q_mean", "train/exploration_scale"):
        assert [s for s, _ in scalars[tag]] == [1000, 2000], tag
    assert all(v == np.float32(0.1) for _, v in scalars["train/exploration_scale"])  # modern: Gaussian 0.1
    # A second run into the same folder gets its own, beside the first.
    assert trainer("gym", *SHORT, "--steps", "600", "--out", str(tmp_path / "other"), "--tensorboard",
                   str(tb)).returncode == 0
    assert sorted(p.name for p in tb.iterdir()) == ["other_1", "run_1"]


def test_bags_keeps_the_best_actor_and_logs_its_statistics(tmp_path, trainer):
    bag, out, tb = reacher_bag(tmp_path / "bag"), tmp_path / "run", tmp_path / "tb"
    result = trainer("bags", str(bag), "--env", "Reacher-v5", "--updates", "300", "--eval-every", "100",
                     "--eval-episodes", "2", "--log-every", "50", "--batch-size", "32", "--hidden", "32", "32",
                     "--out", str(out), "--tensorboard", str(tb), "--threads", "1", "--no-progress")
    assert result.returncode == 0, result.stderr
    rows = _curve(out)
    returns = [float(r["eval_return_mean"]) for r in rows]  # the initial actor, then updates 100, 200, 300
    _, meta = load_policy(out / "best_actor.safetensors")
    assert meta.eval_return == max(returns) and meta.step == [0, 100, 200, 300][int(np.argmax(returns))]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["command"] == "bags" and summary["updates"] == 300 and summary["stopped_by"] == "updates"
    assert summary["best"]["return_mean"] == max(returns) and summary["transitions"] == 600
    # Every tag trainer bags writes (docs/training.md), each the figure the run's CSV files hold.
    scalars = _scalars(next(tb.iterdir()))
    assert set(scalars) == {"eval/mean_reward", "rollout/ep_rew_mean", "train/critic_loss", "train/actor_loss",
                            "train/q_mean", "time/updates_per_s"}
    with (out / "train_stats.csv").open() as f:
        stats = list(csv.DictReader(f))
    for tag, column in (("train/critic_loss", "critic_loss"), ("train/actor_loss", "actor_loss"),
                        ("train/q_mean", "q_mean"), ("time/updates_per_s", "updates_per_s")):
        assert scalars[tag] == [(int(r["update"]), np.float32(r[column])) for r in stats], tag
    assert scalars["eval/mean_reward"] == [(u, np.float32(r)) for u, r in zip([0, 100, 200, 300], returns)]
    assert scalars["rollout/ep_rew_mean"] == [(u, np.float32(r["train_return_recent"]))  # none before the data
                                              for u, r in zip([0, 100, 200, 300], rows) if r["train_return_recent"] != "nan"]

    # A resume keeps the best so far: a later evaluation replaces it only by beating it.
    kept = (out / "best_actor.safetensors").read_bytes()
    more = trainer("bags", str(bag), "--env", "Reacher-v5", "--updates", "500", "--eval-every", "100",
                   "--eval-episodes", "2", "--batch-size", "32", "--hidden", "32", "32", "--out", str(out),
                   "--resume", str(out / "checkpoint.safetensors"), "--threads", "1", "--no-progress")
    assert more.returncode == 0, more.stderr
    resumed = [float(r["eval_return_mean"]) for r in _curve(out)]
    assert len(resumed) == 6 and resumed[:4] == returns
    _, meta = load_policy(out / "best_actor.safetensors")
    assert meta.eval_return == max(resumed)
    assert ((out / "best_actor.safetensors").read_bytes() == kept) == (max(resumed[4:]) <= max(returns))
    assert json.loads((out / "summary.json").read_text())["best"]["return_mean"] == max(resumed)


def test_compare_tabulates_runs_and_plots_their_curves(tmp_path, trainer):
    for name, seed in (("a", "1"), ("b", "2")):
        assert trainer("gym", *SHORT, "--steps", "600", "--seed", seed, "--out", str(tmp_path / name)).returncode == 0
    result = trainer("compare", str(tmp_path / "a"), str(tmp_path / "b"), "--plot", str(tmp_path / "cmp.png"))
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0].split()[:4] == ["run", "command", "env", "algo"]
    for name, seed in (("a", "1"), ("b", "2")):
        summary = json.loads((tmp_path / name / "summary.json").read_text())
        (line,) = [ln for ln in lines if ln.startswith(str(tmp_path / name) + " ")]
        assert f" {seed} " in line and f"{summary['best']['return_mean']:.1f} @ {summary['best']['step']}" in line
    assert (tmp_path / "cmp.png").read_bytes()[:4] == b"\x89PNG"
    bad = trainer("compare", str(tmp_path / "a"), str(tmp_path / "nothing"))
    assert bad.returncode == 2 and "nothing holds no summary.json" in bad.stderr and "Traceback" not in bad.stderr
