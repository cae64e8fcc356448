"""The pip launcher running launch/fleet.yaml: two lockstep Pendulum loops, one recorder of both,
one trainer bags --watch whose actors both policy_nodes take from /ddpg_ros/actor."""

from __future__ import annotations

import json
import os
import re
import signal
import time
from pathlib import Path

import pytest

from ddpg_ros.signing import load_signing_key
from helpers.recording_support import joinable_steps, read_with_mcap
from helpers.launching import alive, fleet_run, start_launcher, wait_for, wait_for_children

pytestmark = pytest.mark.timeout(300)
ROBOTS = ("/robot1", "/robot2")
# Lockstep loops take what CPU the two cores have: a small, early learner exports often enough.
FAST_LEARNER = ["--set", "trainer.export_every=20", "--set", "trainer.learning_starts=200",
                "--set", "trainer.batch_size=64", "--set", "trainer.threads=1"]


def start_fleet(ros, tmp_path, *args):
    return start_launcher(ros, tmp_path, "--robots", "2", "--set", "sim_node.mode=lockstep", "--set", "sim_node.action_timeout=1.0",
                 *FAST_LEARNER, *args, description="fleet.yaml")


def versions_taken(log: str, robot: str) -> list[int]:
    return [int(v) for v in re.findall(rf"\[{robot.strip('/')}.policy_node\]: policy version (\d+) from /ddpg_ros/actor",
                                       log)]


def wait_for_version(read_log, robot: str, at_least: int, timeout: float) -> None:
    """Until `robot`'s policy_node took version `at_least` or a later one: it may skip some, as
    the topic keeps only the newest (depth 1) and the learner exports every 20 updates."""
    end = time.monotonic() + timeout
    while max(versions_taken(read_log(), robot), default=0) < at_least:
        assert time.monotonic() < end, f"{robot} took no version >= {at_least} in {timeout} s:\n{read_log()[-3000:]}"
        time.sleep(0.2)


def test_the_fleet_learns_from_both_loops_into_one_bag_and_ctrl_c_stops_it(ros, tmp_path):
    proc, read_log = start_fleet(ros, tmp_path)
    pids = wait_for_children(read_log, 6)
    assert set(pids) == {"/recorder", "trainer", *(f"{r}/{n}" for r in ROBOTS for n in ("sim_node", "policy_node"))}
    for robot in ROBOTS:  # the learner reads both loops' data ...
        wait_for(read_log, f"/bag {robot}: env ", timeout=200)  # trainer: reading fleet/RUN/bag /robot1: env ...
    # ... and each robot takes an actor exported after that. (Waiting for version 2 was not enough:
    # with two CPU hogs it was learnt from /robot1's data before /robot2 had recorded any.)
    newest = max(v for robot in ROBOTS for v in versions_taken(read_log(), robot))
    for robot in ROBOTS:
        wait_for_version(read_log, robot, newest + 1, timeout=200)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(60) == 0, read_log()
    assert not any(alive(pid) for pid in pids.values())
    log = read_log()
    run = fleet_run(tmp_path / "fleet")
    messages = read_with_mcap(run / "bag")
    for robot in ROBOTS:
        # What the learner learnt of each loop is in the bag, and the bag holds no more than the
        # loop's sim stepped. Not all it stepped: the launcher stops every node at once, and the
        # recorder may miss the last steps still in flight. (Both loops get the CPU unevenly: 361
        # and 830 steps in one run, so no share of the run is each loop's for certain.)
        steps = int(re.search(rf"\[{robot.strip('/')}.sim_node\]: stopped after (\d+) steps", log).group(1))
        learned = int(re.search(rf"trainer: loop {robot}: (\d+) transitions", log).group(1))
        assert 0 < learned <= len(joinable_steps(messages, robot)) <= steps, (learned, steps, log[-3000:])
        versions = {m.policy_version for _, m in messages[f"{robot}/action"]}
        assert max(versions) > 1  # each loop acted with the trainer's actors, a learnt one (a late one takes the newest)
    assert (run / "trainer" / "actor.safetensors").is_file()
    assert_signed(log, tmp_path / "fleet")


def assert_signed(log: str, fleet: Path) -> None:
    """The fleet ran signed: the launcher made the learner's key pair in the run folder, the trainer
    signed with it, and each robot's policy_node took that key's actors only, refusing none, the
    newest version it took in its own actor_state file."""
    key_id = load_signing_key(fleet / "keys" / "learner.key").key_id
    assert "[launcher] made the key pair fleet/keys/learner.key and fleet/keys/learner.pub" in log
    assert f"(ddpg_ros_msgs/Policy), signed by key {key_id}" in log
    for robot in ROBOTS:
        signers = re.findall(rf"\[{robot.strip('/')}.policy_node\]: policy version \d+ from /ddpg_ros/actor "
                             rf"\(env Pendulum-v1, signed by key (\w+)", log)
        assert signers and set(signers) == {key_id}, (robot, signers)
        newest = json.loads((fleet / robot.strip("/") / "actor_state.json").read_text())["newest"]
        assert newest == {key_id: max(versions_taken(log, robot))}, newest
    assert "actor refused" not in log and "actors are taken from anyone" not in log


def wait_for_recorded(bag, what: str, found, timeout: float = 200) -> None:
    """Until `found(messages)` holds for the bag as the recorder writes it (it flushes every 0.5 s)."""
    end = time.monotonic() + timeout
    while not found(read_with_mcap(bag)):
        assert time.monotonic() < end, f"{bag} recorded no {what} in {timeout} s"
        time.sleep(0.3)


def test_a_killed_robot_stops_alone_while_the_other_and_the_learner_go_on(ros, tmp_path):
    proc, read_log = start_fleet(ros, tmp_path)
    pids = wait_for_children(read_log, 6)
    bag = fleet_run(tmp_path / "fleet") / "bag"
    wait_for_recorded(bag, "answers of both robots", lambda m: all(m.get(f"{robot}/action") for robot in ROBOTS))
    newest_at_kill = max(versions_taken(read_log(), "/robot1"))
    killed_at = time.time_ns()  # the recorder's clock: a bag's log times are its receive times
    os.kill(pids["/robot2/sim_node"], signal.SIGKILL)
    wait_for(read_log, "stopping /robot2, the other robots go on", timeout=30)
    end = time.monotonic() + 30
    while alive(pids["/robot2/policy_node"]):
        assert time.monotonic() < end, read_log()
        time.sleep(0.2)
    # robot1 goes on stepping, and the learner goes on: robot1 answers with an actor it exported
    # after the kill, as the bag shows.
    wait_for_recorded(bag, f"/robot1 answer of a version after {newest_at_kill} since the kill", lambda m: any(
        t > killed_at and a.policy_version > newest_at_kill for t, a in m.get("/robot1/action", [])))
    assert all(alive(pids[label]) for label in ("/robot1/sim_node", "/robot1/policy_node", "/recorder", "trainer"))
    proc.send_signal(signal.SIGINT)
    assert proc.wait(60) == 128 + signal.SIGKILL, read_log()  # the launch says a node died
    assert not any(alive(pid) for pid in pids.values())
    stepped = [m for t, m in read_with_mcap(bag)["/robot1/observation"] if t > killed_at and not m.fallback_action]
    assert stepped, "robot1 made no step on an answer after the kill"
