"""`make demo`'s script, short: the closed loop runs, learns a little, and ends cleanly."""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import subprocess
import sys

import pytest

from ddpg_ros.ddpg.checkpoint import load_policy
from helpers.ros_testing import new_domain
from helpers.ros_testing import ROOT, ros_env
from trainer.evaluation import random_policy_return

pytestmark = pytest.mark.timeout(360)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_demo_learns_in_the_closed_loop_and_stops_every_process(tmp_path):
    """Until the noise-free evaluation reaches -400 on Pendulum-v1 (a random policy: about
    -1200; the README's run got there in about 30 s), or 150 s; then every process stops."""
    result = subprocess.run(
        [sys.executable, "-m", "demo", "--out", str(tmp_path), "--time-limit", "150", "--target-return", "-400",
         "--eval-every", "1000", "--eval-episodes", "5", "--export-every", "100", "--split-s", "5"],
        cwd=ROOT, env={**ros_env(new_domain()), "PYTHONPATH": str(ROOT)}, capture_output=True, text=True,
        timeout=300)
    out = result.stdout
    assert result.returncode == 0, out + result.stderr
    assert "[demo] all processes stopped cleanly" in out
    (run,) = tmp_path.glob("demo-*")
    launcher_log = (run / "logs" / "launcher.log").read_text()
    pids = [int(p) for p in re.findall(r"started \S+ \(pid (\d+)\)", launcher_log)]
    assert len(pids) == 3 and not any(_alive(p) for p in pids), launcher_log[-2000:]

    # The printed curve is the CSV's, starting with the initial actor.
    with (run / "trainer" / "learning_curve.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) >= 2 and float(rows[0]["step"]) == 0 and float(rows[-1]["step"]) > 0
    assert "learning curve (noise-free evaluation of the exported actor):" in out
    assert f"{float(rows[-1]['eval_return_mean']):.1f}" in out
    # It learned: the best evaluation beats random actions by a wide margin.
    best, random_return = max(float(r["eval_return_mean"]) for r in rows), random_policy_return("Pendulum-v1")
    assert best >= random_return + 500, (best, random_return, [r["eval_return_mean"] for r in rows])
    assert (run / "trainer" / "learning_curve.png").read_bytes()[:4] == b"\x89PNG"

    # The loop ran on the trainer's actors, delivered over the actor topic with no file shared:
    # policy_node took them, the recorder kept all.
    policy = json.loads((run / "logs" / "policy.json").read_text())
    assert policy["checkpoint"] == "" and policy["actor_topic"] == "/ddpg_ros/actor"
    assert policy["actors_taken"] >= 3 and policy["actors_refused"] == 0, policy
    assert "the recorder has" in out
    published, recorded = map(int, re.search(r"published (\d+) observations .* the recorder has (\d+)", out).groups())
    assert published > 1000 and recorded >= published - 1
    assert len(list((run / "bags" / "loop").glob("*.mcap"))) >= 2  # split every 5 s
    actor, meta = load_policy(run / "trainer" / "actor.safetensors")
    assert meta.env_id == "Pendulum-v1" and meta.step > 0
    assert (run / "trainer" / "checkpoint.safetensors").exists()


def test_demo_runs_a_task_file_named_relative_to_where_it_starts(tmp_path):
    """--env cart_pole/task.yaml from the folder that holds it: the trainer (run in the repository)
    and the loop's nodes (run in the run folder) both find the task, and everything stops cleanly."""
    task = shutil.copytree(ROOT / "examples" / "cart_pole", tmp_path / "cart_pole") / "task.yaml"
    result = subprocess.run(
        [sys.executable, "-m", "demo", "--env", "cart_pole/task.yaml", "--out", str(tmp_path / "runs"),
         "--time-limit", "20", "--eval-every", "500", "--eval-episodes", "1", "--export-every", "100"],
        cwd=tmp_path, env={**ros_env(new_domain()), "PYTHONPATH": str(ROOT)}, capture_output=True, text=True,
        timeout=200)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "[demo] all processes stopped cleanly" in result.stdout
    (run,) = (tmp_path / "runs").glob("demo-*")
    sim = json.loads((run / "logs" / "sim.json").read_text())
    assert sim["env_id"] == str(task) and sim["steps"] > 0, sim
    _, meta = load_policy(run / "trainer" / "actor.safetensors")
    assert meta.env_id == str(task) and meta.task_digest
