"""A task file wherever an env id goes, through the programs as a user runs them: the actor
`trainer gym --env examples/cart_pole/task.yaml` trains is evaluated, put through the
robustness grid, run live on sim_node through policy_node, and trained on again from the bags
that loop recorded; and a task changed since training is a warning naming both digests."""

from __future__ import annotations

import dataclasses
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from conftest import run_trainer
from ddpg_ros.ddpg.checkpoint import load_policy, save_policy
from ddpg_ros.ddpg.policy import Policy
from ddpg_ros.envs import env_for_actor, make_env
from ddpg_ros.perturbation import Perturbation
from ddpg_ros.task.env import current_digest
from helpers.recording_support import record_loop
from helpers.ros_testing import ROOT, read_json
from trainer.evaluation import episode_returns
from trainer.robustness_live import loop_specs

pytestmark = pytest.mark.timeout(300)

TASK = ROOT / "examples" / "cart_pole" / "task.yaml"
EPISODES = 5
# 1000 random steps, then 2000 with updates: 10 s on one thread; its episodes last 10 to 30 steps.
TRAIN = ["gym", "--env", "examples/cart_pole/task.yaml", "--steps", "3000", "--eval-every", "3000",
         "--eval-episodes", "2", "--learning-starts", "1000", "--hidden", "64", "64", "--batch-size", "64",
         "--threads", "1", "--no-progress"]
SMALL_BAGS = ["--hidden", "32", "32", "--batch-size", "32", "--eval-every", "100", "--eval-episodes", "1",
              "--threads", "1", "--no-progress"]
WIDER_CART = ("RAIL_HALF_LENGTH = 2.0", "RAIL_HALF_LENGTH = 1.5")  # an edit of the example's reward


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    """The actor of a short `trainer gym --env examples/cart_pole/task.yaml`, run from the repository."""
    out = tmp_path_factory.mktemp("task_run") / "run"
    result = run_trainer(*TRAIN, "--out", str(out))
    assert result.returncode == 0, result.stdout + result.stderr
    return out / "actor.safetensors"


def _printed_return(stdout: str) -> float:
    """The mean return `trainer eval` prints."""
    return float(re.search(r": return (-?\d+\.\d+) \+-", stdout).group(1))


def _actor_on_a_copy(trained: Path, tmp_path: Path) -> tuple[Path, Path]:
    """(actor, task file): the trained actor saved as if trained on a copy of examples/cart_pole in
    `tmp_path`, the same task and digest, so that a test can change the task under it."""
    task = shutil.copytree(TASK.parent, tmp_path / "cart_pole") / "task.yaml"
    actor, meta = load_policy(trained)
    moved = tmp_path / "actor.safetensors"
    save_policy(moved, actor, dataclasses.replace(meta, env_id=str(task)))
    assert current_digest(task) == meta.task_digest
    return moved, task


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new))


def test_the_checkpoint_records_the_tasks_absolute_path_and_digest(trained):
    _, meta = load_policy(trained)
    assert meta.env_id == str(TASK) and meta.task_digest == current_digest(TASK)


def test_the_live_lockstep_return_is_trainer_evals(trained, ros, tmp_path):
    """sim_node runs the task in lockstep through policy_node with the parameters of trainer
    robustness --live (episode k reset with seed k, as trainer eval resets it). What the loop adds
    is float32 observations, which the actor computes in anyway: the returns must agree to 1e-4,
    where a step more or fewer changes one by about 1 in its 10 to 30."""
    _, meta = load_policy(trained)
    stats = tmp_path / "sim.json"
    nodes = {spec.name: ros.node(spec.executable, spec.parameters)
             for spec in loop_specs(trained, meta.env_id, 0, EPISODES, Perturbation(), np.ones(meta.obs_dim), stats)}
    assert nodes["sim_node"].wait(120) == 0, nodes["sim_node"].log()
    sim = read_json(stats)
    live = np.array(sim["episode_returns"])
    assert sim["episodes"] == EPISODES and sim["deadline_misses"] == 0, sim
    env = make_env(meta.env_id)
    offline = episode_returns(env_for_actor(env, meta.config), Policy.load(trained), range(EPISODES))
    env.close()
    np.testing.assert_allclose(live, offline, rtol=1e-4)
    assert len(set(np.round(live, 3))) > 1  # five different episodes, not one five times
    # trainer eval from another folder (the checkpoint's absolute task path), and with --env relative.
    elsewhere = run_trainer("eval", str(trained), "--episodes", str(EPISODES), cwd=tmp_path)
    relative = run_trainer("eval", str(trained), "--env", "examples/cart_pole/task.yaml", "--episodes", str(EPISODES))
    for evaluated in (elsewhere, relative):
        assert evaluated.returncode == 0 and evaluated.stderr == "", evaluated.stderr
        assert abs(_printed_return(evaluated.stdout) - live.mean()) <= 0.005 + 1e-9, (evaluated.stdout, live)
    assert "changed since" not in nodes["policy_node"].log() and "could not check" not in nodes["policy_node"].log()


def test_trainer_eval_warns_naming_both_digests_once_the_task_changed(trained, tmp_path):
    actor, task = _actor_on_a_copy(trained, tmp_path)
    trained_digest = load_policy(actor)[1].task_digest
    before = run_trainer("eval", str(actor), "--episodes", "2", cwd=tmp_path)
    assert before.returncode == 0 and "changed" not in before.stderr, before.stderr
    _edit(task.parent / "reward.py", *WIDER_CART)
    after = run_trainer("eval", str(actor), "--episodes", "2", cwd=tmp_path)
    assert after.returncode == 0, after.stderr
    (line,) = after.stderr.splitlines()
    assert line.startswith(f"trainer: warning: {task} has changed since the actor was trained")
    assert f"task digest then {trained_digest[:16]}, now {current_digest(task)[:16]}" in line
    assert _printed_return(after.stdout) != _printed_return(before.stdout)  # the edited reward is what ran


@pytest.mark.parametrize("change", ["reward edited", "model removed"])
def test_policy_node_warns_when_its_actors_task_changed_and_answers_all_the_same(trained, ros, tmp_path, change):
    actor, task = _actor_on_a_copy(trained, tmp_path)
    then = load_policy(actor)[1].task_digest[:16]
    if change == "reward edited":
        _edit(task.parent / "reward.py", *WIDER_CART)
        warning = (f"{task} has changed since the actor was trained (task digest then {then}, now "
                   f"{current_digest(task)[:16]})")
    else:
        (task.parent / "cart_pole.xml").unlink()
        warning = (f"could not check whether the task changed since the actor was trained (task digest then {then}): "
                   f"task {task}: model: no such file")
    policy = ros.node("policy_node", {"checkpoint": str(actor)})
    sim = ros.node("sim_node", {"env_id": str(TASK), "mode": "lockstep", "action_timeout": 5.0, "max_steps": 20,
                                "publish_joint_states": False, "stats_file": str(tmp_path / "sim.json")})
    assert sim.wait(90) == 0, sim.log()
    stats = read_json(tmp_path / "sim.json")
    assert stats["steps"] == 20 and stats["deadline_misses"] == 0, stats  # every step answered
    assert policy.proc.poll() is None
    (line,) = [entry for entry in policy.log().splitlines() if "task digest then" in entry]
    assert "[WARN]" in line and warning in line, line


def test_trainer_robustness_runs_the_grid_on_the_task(trained, tmp_path):
    out = tmp_path / "r.json"
    result = run_trainer("robustness", str(trained), "--env", "examples/cart_pole/task.yaml", "--obs-noise", "0",
                         "0.5", "--action-delay-ms", "0", "10", "--episodes", "3", "--json", str(out),
                         "--plot", str(tmp_path / "r.png"), "--no-progress")
    assert result.returncode == 0, result.stderr
    grid = read_json(out)
    evaluated = run_trainer("eval", str(trained), "--episodes", "3")
    assert f"{grid['nominal']['return_mean']:.2f}" == f"{_printed_return(evaluated.stdout):.2f}"
    assert len(grid["nominal"]["obs_std"]) == 7 and len(grid["cells"]) == 4
    assert grid["cells"][0]["return_mean"] == grid["nominal"]["return_mean"]
    assert len({c["return_mean"] for c in grid["cells"]}) > 1  # the noise and the delay did something


def test_trainer_bags_trains_on_what_sim_node_recorded_of_the_task(trained, ros, tmp_path):
    """The recorded observations carry the task's absolute path (header.frame_id), which trainer
    bags takes as its env id; a resumed run given --env relative names the same task."""
    (tmp_path / "rec").mkdir()
    loop = record_loop(ros, tmp_path / "rec", env_id=str(TASK), steps=300, exploration="gaussian", sigma=0.5,
                       checkpoint=trained)
    assert loop.recorder_exit == 0 and loop.sim["steps"] == 300
    out = tmp_path / "run"
    first = run_trainer("bags", str(loop.bag), "--updates", "100", "--out", str(out), *SMALL_BAGS)
    assert first.returncode == 0, first.stdout + first.stderr
    assert re.search(r"300 transitions; episodes: [1-9]\d* terminated", first.stdout), first.stdout
    resumed = run_trainer("bags", str(loop.bag), "--env", "examples/cart_pole/task.yaml", "--updates", "200",
                          "--resume", str(out / "checkpoint.safetensors"), "--out", str(out), *SMALL_BAGS)
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    _, meta = load_policy(out / "actor.safetensors")
    assert meta.env_id == str(TASK) and meta.task_digest == current_digest(TASK) and meta.step == 200
