"""The fleet across hosts (issue 23): robot hosts and a learner host, each a network namespace
on one switch (benchmarks/netns_hosts.py), the processes' environments a real machine's
(ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET, one ROS_DOMAIN_ID; UDPv4 only, so nothing takes the
shared-memory path past the network). The robot's policy_node takes its actor from the learner's
`trainer bags --watch --publish-actor` and the learner's recorder records the robot's loop, all of
it through the robot's interface. With signed actors (issue 34), what an intruder host on the
domain sends is refused on every robot while the learner's next actor is taken. Needs root
(`ip netns`); skipped with the reason where not, failed under CI=true.
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
from pathlib import Path

import numpy as np
import pytest

from ddpg_ros.ddpg.policy import Policy
from helpers.recording_support import read_with_mcap
from ddpg_ros.signing import generate_keys, load_signing_key
from helpers.ros_testing import ROOT, new_domain
from helpers.tools import tool_missing

sys.path.insert(0, str(ROOT / "benchmarks"))  # the hosts and the fleet's commands: one home, the benchmark's
from fleet_hosts import ACTOR_TOPIC, TAKEN, host_env, node_argv  # noqa: E402
from fleet_traffic import bag_payload, policy_message_size  # noqa: E402
from netns_hosts import HostProcesses, Network, namespaces_permitted  # noqa: E402

pytestmark = pytest.mark.timeout(300)

ENV = "Pendulum-v1"
STEPS, EPISODE_STEPS = 200, 100


@contextlib.contextmanager
def _hosts(tmp: Path, names: list[str]):
    """Hosts `names`, deleted at the end, and their processes, stopped before that (the trainer first)."""
    why_not = namespaces_permitted()
    if why_not:
        tool_missing(f"network namespaces are not permitted here (needs root): {why_not}")
    domain = new_domain()
    with Network(f"t{os.getpid()}", names) as net:
        processes = HostProcesses(net, lambda host: host_env(net, host, domain), tmp, tmp)
        try:
            yield processes
        finally:
            processes.stop(["trainer"])


@pytest.fixture
def hosts(tmp_path):
    """`learner` and `robot1`."""
    with _hosts(tmp_path, ["learner", "robot1"]) as processes:
        yield processes


def _start_fleet_of_one(hosts: HostProcesses, tmp: Path) -> None:
    """The trainer (its initial actor published), the robot's loop taking it, then the recorder,
    which the sim waits for: every step is answered by the actor and recorded."""
    hosts.start("learner", "trainer", [
        sys.executable, "-m", "trainer.cli", "bags", "--watch", str(tmp / "bags"), "--env", ENV, "--out",
        str(tmp / "run"), "--learning-starts", "100000", "--threads", "1", "--no-progress", "--poll-every", "0.3",
        "--publish-actor", ACTOR_TOPIC])
    hosts.wait_for("trainer", "trainer: waiting for data", 120)
    hosts.start("robot1", "policy", node_argv("policy_node", {"actor_topic": ACTOR_TOPIC, "exploration": "none"},
                                               "/robot1"))
    hosts.start("robot1", "sim", node_argv("sim_node", {
        "env_id": ENV, "mode": "lockstep", "max_steps": STEPS, "max_episode_steps": EPISODE_STEPS,
        "action_timeout": 1.0, "wait_for_recorder": True, "publish_joint_states": False}, "/robot1"))
    hosts.wait_for("policy", TAKEN, 120)
    hosts.start("learner", "recorder", node_argv("recorder", {"output": str(tmp / "bags" / "fleet"),
                                                              "namespaces": ["/robot1"]}))


def test_a_robot_host_takes_the_learner_hosts_actor_and_the_learner_records_its_loop(tmp_path, hosts):
    (tmp_path / "bags").mkdir()
    before = hosts.net.counters("robot1")
    _start_fleet_of_one(hosts, tmp_path)
    assert hosts.procs["sim"].wait(120) == 0, hosts.log("sim")
    # The recorder closes the bag before the trainer stops (exit 130, by SIGINT) and reads the last of it.
    codes = hosts.stop(["policy"], ["recorder"], ["trainer"])
    assert codes == {"sim": 0, "policy": 0, "recorder": 0, "trainer": 130}, (hosts.log("recorder"),
                                                                             hosts.log("trainer"))
    assert f"trainer: loop /robot1: {STEPS} transitions" in hosts.log("trainer")
    crossed = {key: value - before[key] for key, value in hosts.net.counters("robot1").items()}
    assert f"policy version 1 {TAKEN}" in hosts.log("policy") and "Traceback" not in hosts.log("policy")
    # The learner's bag holds the robot's loop whole: every observation the sim published, each
    # answered by the learner's exported actor (version 1, its action on that observation).
    messages = read_with_mcap(tmp_path / "bags" / "fleet")
    observations, actions = messages["/robot1/observation"], messages["/robot1/action"]
    assert len(observations) == STEPS + STEPS // EPISODE_STEPS and "__errors__" not in messages
    asked = {(o.episode, o.step): np.array(o.observation, dtype=np.float32) for _, o in observations
             if not (o.truncated or o.terminated)}
    assert sorted((a.episode, a.step) for _, a in actions) == sorted(asked)
    actor = Policy.load(tmp_path / "run" / "actor.safetensors")
    for _, action in actions:
        assert action.policy_version == 1
        assert np.allclose(action.action, actor(asked[action.episode, action.step]), atol=1e-5)
    # All of it crossed the robot's interface: the actor in, the loop's messages out.
    payload = bag_payload(tmp_path / "bags" / "fleet", 0, 2**63 - 1)
    assert crossed["rx_bytes"] > policy_message_size(tmp_path / "run" / "actor.safetensors", ENV)
    assert crossed["tx_bytes"] > sum(topic["bytes"] for topic in payload.values())


ROBOTS = ["robot1", "robot2"]


def _start_signed_fleet(hosts: HostProcesses, tmp: Path, learner_pub: Path, learner_key: Path) -> None:
    """A learner exporting a signed actor every 250 steps, and a policy_node on each robot host that
    trusts its key alone; until each robot took the first."""
    hosts.start("learner", "trainer", [
        sys.executable, "-m", "trainer.cli", "gym", "--env", ENV, "--steps", "100000", "--eval-every", "250",
        "--eval-episodes", "1", "--learning-starts", "100", "--batch-size", "64", "--threads", "1", "--no-progress",
        "--out", str(tmp / "run"), "--publish-actor", ACTOR_TOPIC, "--signing-key", str(learner_key)])
    for robot in ROBOTS:
        hosts.start(robot, robot, node_argv("policy_node", {
            "actor_topic": ACTOR_TOPIC, "trusted_keys": [str(learner_pub)], "exploration": "none"}, f"/{robot}"))
    for robot in ROBOTS:
        hosts.wait_for(robot, TAKEN, 180)


def _taken_versions(log: str) -> list[int]:
    return [int(v) for v in re.findall(rf"policy version (\d+) {re.escape(TAKEN)}", log)]


def test_an_intruder_hosts_actors_are_refused_on_every_robot_while_the_learners_next_is_taken(tmp_path):
    keys = tmp_path / "keys"
    learner_key, learner_pub = generate_keys(keys, "learner")
    intruder_key, _ = generate_keys(keys, "intruder")
    learner, intruder = load_signing_key(learner_key), load_signing_key(intruder_key)
    refusals = {"forged": f"bad signature for key {learner.key_id}", "unsigned": "unsigned, and trusted_keys is set",
                "replayed": f"the newest taken from key {learner.key_id}",
                "crafted": f"signed by key {intruder.key_id}, which is not one of trusted_keys"}
    with _hosts(tmp_path, ["learner", *ROBOTS, "intruder"]) as hosts:
        _start_signed_fleet(hosts, tmp_path, learner_pub, learner_key)
        hosts.start("intruder", "intruder", [sys.executable, str(ROOT / "tests" / "helpers" / "intruder.py"),
                                             str(intruder_key), str(len(ROBOTS))])
        assert hosts.procs["intruder"].wait(240) == 0, hosts.log("intruder")
        sent = dict(re.findall(r"intruder: sent (\w+) version (\d+)", hosts.log("intruder")))
        assert sorted(sent) == sorted(refusals), hosts.log("intruder")
        for robot in ROBOTS:
            hosts.wait_for(robot, "actor refused", 60, count=len(refusals))
            refused_at = len(hosts.log(robot))
            hosts.wait_for(robot, TAKEN, 180, count=len(_taken_versions(hosts.log(robot))) + 1)
            log = hosts.log(robot)
            lines = [line for line in log.splitlines() if "actor refused" in line]
            for name, reason in refusals.items():
                assert any(f"version {sent[name]}" in line and reason in line for line in lines), (name, log)
            assert len(lines) == len(refusals) and all("[ERROR]" in line for line in lines), log
            # The learner's next actor, taken after every refusal, and never one the intruder sent.
            assert _taken_versions(log[refused_at:]) and f"signed by key {intruder.key_id}" not in log[refused_at:]
            assert all(f"signed by key {learner.key_id}" in line for line in log.splitlines() if TAKEN in line), log
            assert "Traceback" not in log
        codes = hosts.stop(["trainer"], ROBOTS)
    assert codes == {"trainer": 130, "robot1": 0, "robot2": 0, "intruder": 0}, codes
