"""`make demo`'s script, short: the closed loop runs, learns a little, and ends cleanly."""

from __future__ import annotations

import csv
import json
import re
import shutil
import stat
import subprocess
import sys

import pytest

import yaml

from ddpg_ros.ddpg.checkpoint import load_policy
from ddpg_ros.ros.names import ACTOR_TOPIC
from ddpg_ros.signing import load_signing_key, load_trusted_keys
from helpers.clips import assert_clip_of, first_episode_steps
from helpers.launching import alive, launched_pids
from helpers.recording_support import read_with_mcap
from helpers.ros_testing import new_domain
from helpers.ros_testing import ROOT, ros_env
from trainer.evaluation import random_policy_return

pytestmark = pytest.mark.timeout(360)


def _run_demo(out, options: list[str], timeout_s: int) -> subprocess.CompletedProcess:
    """`python -m demo` into `out` on a domain of its own, evaluating every 1000 updates and
    exporting every 100, with `options` on top."""
    return subprocess.run(
        [sys.executable, "-m", "demo", "--out", str(out), "--eval-every", "1000", "--export-every", "100",
         "--split-s", "5", *options],
        cwd=ROOT, env={**ros_env(new_domain()), "PYTHONPATH": str(ROOT)}, capture_output=True, text=True,
        timeout=timeout_s)


def test_demo_learns_in_the_closed_loop_and_stops_every_process(tmp_path):
    """Until the noise-free evaluation reaches -400 on Pendulum-v1 (a random policy: about
    -1200; the README's run got there in about 30 s), or 150 s; then every process stops."""
    result = _run_demo(tmp_path, ["--time-limit", "150", "--target-return", "-400", "--eval-episodes", "5"], 300)
    out = result.stdout
    assert result.returncode == 0, out + result.stderr
    assert "[demo] all processes stopped cleanly" in out
    (run,) = tmp_path.glob("demo-*")
    pids = launched_pids((run / "logs" / "launcher.log").read_text()).values()
    assert len(pids) == 3 and not any(alive(p) for p in pids), (run / "logs" / "launcher.log").read_text()[-2000:]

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
    assert policy["checkpoint"] == "" and policy["actor_topic"] == ACTOR_TOPIC
    assert policy["actors_taken"] >= 3 and policy["actors_refused"] == 0, policy
    _assert_signed(run, out, [(policy, run / "logs" / "actor_state.json")])
    assert "the recorder has" in out
    published, recorded = map(int, re.search(r"published (\d+) observations .* the recorder has (\d+)", out).groups())
    assert published > 1000 and recorded >= published - 1
    assert len(list((run / "bags" / "loop").glob("*.mcap"))) >= 2  # split every 5 s
    actor, meta = load_policy(run / "trainer" / "actor.safetensors")
    assert meta.env_id == "Pendulum-v1" and meta.step > 0
    assert (run / "trainer" / "checkpoint.safetensors").exists()


def _assert_signed(run, out: str, loops: list[tuple[dict, object]]) -> None:
    """The run was signed: its own key pair in RUN/keys (the private key 0600), the trainer signed
    with it, and each loop's policy_node (its stats, its actor_state file) took its actors by that
    key only, never saying it takes them from anyone."""
    key_id = load_signing_key(run / "keys" / "learner.key").key_id
    assert stat.S_IMODE((run / "keys" / "learner.key").stat().st_mode) == 0o600
    assert list(load_trusted_keys([str(run / "keys" / "learner.pub")])) == [key_id]
    assert f"(ddpg_ros_msgs/Policy), signed by key {key_id}" in out
    for policy, actor_state in loops:
        assert policy["last_actor_key_id"] == key_id, policy
        assert json.loads(actor_state.read_text())["newest"] == {key_id: policy["policy_version"]}
    assert "actors are taken from anyone" not in (run / "logs" / "launcher.log").read_text()


def _versions_in_step_order(actions: list) -> list[int]:
    """The policy_version of a loop's recorded actions, in the order the sim stepped them."""
    return [a.policy_version for a in sorted((m for _, m in actions), key=lambda a: (a.episode, a.step))]


def test_demo_fleet_of_two_loops_each_stepped_on_the_learners_actors(tmp_path):
    """`python -m demo --robots 2` for 1000 updates: /robot1 and /robot2 (seeds 1 and 2) each step,
    take the one trainer's actors from ACTOR_TOPIC in increasing versions (one loop from the
    first), are recorded into the one bag, and the report gives each loop's steps, misses and last actor
    version as its nodes' stats files hold them; every process stops cleanly. It stops at an
    update count, not at a time: on a loaded machine starting the five processes can take all of
    a 30 s limit. 1000 updates are 11 exports (every 100): a loop whose policy_node starts as
    late as 700 updates after the first still takes three."""
    result = _run_demo(tmp_path, ["--robots", "2", "--updates", "1000", "--time-limit", "200", "--eval-episodes", "1"],
                       300)
    out = result.stdout
    assert result.returncode == 0, out + result.stderr
    assert "[demo] all processes stopped cleanly" in out
    (run,) = tmp_path.glob("demo-*")
    pids = launched_pids((run / "logs" / "launcher.log").read_text()).values()
    assert len(pids) == 5 and not any(alive(p) for p in pids), out[-3000:]
    _assert_two_loops_launched(run)
    messages = read_with_mcap(run / "bags" / "loop")
    learned = dict(re.findall(r"^trainer: loop (/robot\d): (\d+) transitions", out, re.MULTILINE))
    total = int(re.search(r"after \d+ updates on (\d+) transitions", out).group(1))
    assert sorted(learned) == ["/robot1", "/robot2"] and total == sum(map(int, learned.values())), out[-3000:]
    first_versions = [_assert_loop_reported(run, ns, out, messages, learned[ns]) for ns in ("/robot1", "/robot2")]
    _assert_signed(run, out, [(json.loads((run / "logs" / ns / "policy.json").read_text()),
                               run / "logs" / ns / "actor_state.json") for ns in ("robot1", "robot2")])
    # The trainer learns from the bag alone, so version 2 exists only once actions on version 1
    # were recorded: some loop's first recorded action is on the first actor.
    assert min(first_versions) == 1, first_versions


def _assert_two_loops_launched(run) -> None:
    """The demo's loop.yaml: one recorder of both namespaces, and each loop's nodes seeded with its number."""
    nodes = yaml.safe_load((run / "loop.yaml").read_text())["nodes"]
    recorder = next(n for n in nodes if n["executable"] == "recorder")
    assert recorder["parameters"]["namespaces"] == ["/robot1", "/robot2"]
    seeds = {(n["namespace"], n["executable"]): n["parameters"]["seed"] for n in nodes if "seed" in n["parameters"]}
    assert seeds == {("/robot1", "sim_node"): 1, ("/robot1", "policy_node"): 1,
                     ("/robot2", "sim_node"): 2, ("/robot2", "policy_node"): 2}


def _assert_loop_reported(run, ns: str, out: str, messages: dict, learned: str) -> int:
    """One loop of the demo fleet: it stepped on the trainer's actors in increasing versions, and
    the report says what its stats files and the bag hold. The version of its first recorded action."""
    sim = json.loads((run / "logs" / ns.strip("/") / "sim.json").read_text())
    policy = json.loads((run / "logs" / ns.strip("/") / "policy.json").read_text())
    assert sim["steps"] > 0 and policy["actor_topic"] == ACTOR_TOPIC and policy["checkpoint"] == "", (sim, policy)
    assert policy["actors_taken"] >= 3 and policy["actors_refused"] == 0, policy
    versions = _versions_in_step_order(messages[f"{ns}/action"])
    # A loop whose policy_node starts late takes the newest actor (transient local, depth 1), and
    # its first action may be on version 3, the other loop's data having paid for 200 updates
    # already. So each loop's versions only increase.
    assert versions == sorted(versions) and len(set(versions)) >= 2, sorted(set(versions))
    assert policy["policy_version"] >= versions[-1]
    assert (f"[demo] loop {ns}: {sim['steps']} steps " in out
            and f" {sim['deadline_misses']} deadline misses, actor version {policy['policy_version']} " in out
            and f"the trainer learned from {learned} transitions" in out), out[-3000:]
    # What the report says was recorded is what the bag holds; not all that was published on a
    # loaded machine, where the one recorder of two loops can lag 1.5 s behind a sim at the stop
    # and the observations of that tail are lost as the nodes stop together.
    recorded = len(messages[f"{ns}/observation"])
    assert f"published {sim['steps'] + sim['episodes']} observations and the recorder has {recorded} " in out
    return versions[0]


def test_demo_runs_a_task_file_named_relative_to_where_it_starts(tmp_path):
    """--env cart_pole/task.yaml and --out runs from the folder that holds them: the trainer (run in
    the repository) and the loop's nodes (run in the run folder) both find the task and the run
    folder, and everything stops cleanly.
    It stops after 20 updates (from 200 transitions), not at a time a loaded machine may spend
    starting the nodes (0 steps in a 20 s limit, beside other test modules)."""
    task = shutil.copytree(ROOT / "examples" / "cart_pole", tmp_path / "cart_pole") / "task.yaml"
    result = subprocess.run(
        [sys.executable, "-m", "demo", "--env", "cart_pole/task.yaml", "--out", "runs",
         "--updates", "20", "--time-limit", "200", "--eval-every", "500", "--eval-episodes", "1",
         "--export-every", "10", "--", "--learning-starts", "200"],
        cwd=tmp_path, env={**ros_env(new_domain()), "PYTHONPATH": str(ROOT)}, capture_output=True, text=True,
        timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "[demo] all processes stopped cleanly" in result.stdout
    (run,) = (tmp_path / "runs").glob("demo-*")
    sim = json.loads((run / "logs" / "sim.json").read_text())
    assert sim["env_id"] == str(task) and sim["steps"] > 0, sim
    _, meta = load_policy(run / "trainer" / "actor.safetensors")
    assert meta.env_id == str(task) and meta.task_digest
    # The final actor's first episode (--seed 0) as a clip, named in the report.
    clip = run / "trainer" / "videos" / "final.mp4"
    assert f"[demo] final actor: clip {clip}: " in result.stdout and f", clip {clip}" in result.stdout
    assert_clip_of(clip, first_episode_steps(run / "trainer" / "actor.safetensors", 0))
