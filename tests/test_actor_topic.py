"""Actors over a topic (issue 23): `trainer bags|gym --publish-actor TOPIC` publishes each export
as a ddpg_ros_msgs/Policy, and policy_node `-p actor_topic:=TOPIC` takes them, between real
processes: a node started without a checkpoint starts answering with the first one, every loop
of a fleet takes each new version, a late joiner gets the newest (transient local), bad messages
are refused and counted while the loop keeps its actor (or, with none yet, keeps waiting), an
actor that does not fit the node's interface file is refused, and a trainer that ended or was
killed leaves the loops their actors, a resumed one publishing the next."""

from __future__ import annotations

import functools
import hashlib
import io
import json
import signal
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from ddpg_ros_msgs.msg import Action, Observation
from ddpg_ros_msgs.msg import Policy as PolicyMessage
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist
from std_msgs.msg import Float64MultiArray

from ddpg_ros.ddpg.checkpoint import load_policy, load_policy_bytes
from ddpg_ros.ddpg.policy import Policy
from ddpg_ros.ros import loop_qos
from ddpg_ros.ros.names import ACTOR_TOPIC  # global: one learner's actors for every loop of the fleet
from helpers.policy_messages import message, policy_file
from helpers.recording_support import wait_for_log
from helpers.ros_testing import ROOT, NodeProcess, Probe, make_checkpoint, read_json, ros_env

pytestmark = pytest.mark.timeout(400)

ENV = "Pendulum-v1"  # obs_dim 3, act_dim 1
TAKEN = f"from {ACTOR_TOPIC} (env"  # policy_node's line for an actor taken from the topic
REFUSED = "actor refused"


def _versions_taken(node: NodeProcess) -> list[int]:
    """The versions `node` logged taking from the actor topic, in order."""
    return [int(line.split("policy version ")[1].split()[0]) for line in node.log().splitlines() if TAKEN in line]


def _file_version(path: Path) -> int:
    return load_policy(path)[1].policy_version


def _diagnostics_values(diagnostics: list, node_name: str) -> dict[str, str]:
    """The newest /diagnostics values of policy_node `node_name`'s status."""
    for _, array in reversed(diagnostics):
        for status in array.status:
            if status.name == f"{node_name}: policy":
                return {kv.key: kv.value for kv in status.values} | {"message": status.message}
    return {}


def _trainer(ros, tmp: Path, log_name: str, *args: str):
    """`trainer ...` on the test's ROS domain, its output in tmp/log_name."""
    env = {**ros_env(ros.domain), "PYTHONPATH": str(ROOT)}
    return ros.process([sys.executable, "-m", "trainer.cli", *args], tmp / log_name, cwd=ROOT, env=env)


def _bad_messages(tmp_path: Path, running: Path, good: bytes) -> list[tuple[PolicyMessage, str]]:
    """Policy messages policy_node refuses while it runs `running`, each with what its one log line says
    (a crafted file's reason is the parser's: only that it is refused, with its version, is asserted)."""
    other_env = make_checkpoint(tmp_path / "car.safetensors", "MountainCarContinuous-v0").read_bytes()
    wider = make_checkpoint(tmp_path / "wider.safetensors", ENV, last_action_in_observation=True).read_bytes()
    pickled = io.BytesIO()
    torch.save(Policy.load(running).actor.state_dict(), pickled)
    return [
        (message(policy_file([1, 2, 3]), 1), f"{ACTOR_TOPIC} version 1"),  # metadata that is a JSON list
        (message(policy_file({"kind": "ddpg_ros.policy", "format_version": 1, "env_id": ENV, "obs_dim": float("inf")}),
                  1), f"{ACTOR_TOPIC} version 1"),
        (message(good, 2, sha256=hashlib.sha256(b"another file").hexdigest()), "has sha256"),
        (message(good[:len(good) // 2], 3), "truncated or corrupt safetensors"),
        (message(other_env, 4, env_id="MountainCarContinuous-v0"),  # refused before a tensor is built
         "an actor for obs_dim=2, act_dim=1; expected obs_dim=3, act_dim=1"),
        (message(wider, 5), "new actor has obs_dim=3, act_dim=1, input 4"),
        (message(pickled.getvalue(), 6), "is a pickle/torch.save file; ddpg_ros refuses to unpickle"),
        (message(good, 7, env_id="MountainCarContinuous-v0"),
         "the message says env 'MountainCarContinuous-v0', its actor is for 'Pendulum-v1'"),
    ]


def _assert_each_answer_is_its_versions_action(actions: list, observations: list, actors: dict[int, Policy]) -> int:
    """Each recorded Action is the action of its policy_version's actor on the observation it
    answers; how many answers the newest version gave."""
    sent = {(o.episode, o.step): np.array(o.observation, dtype=np.float32) for _, o in observations}
    newest, checked = max(actors), 0
    for _, a in actions:
        if (a.episode, a.step) in sent:
            assert np.allclose(a.action, actors[a.policy_version](sent[(a.episode, a.step)]), atol=1e-5)
            checked += a.policy_version == newest
    return checked


def test_bad_actor_messages_are_refused_counted_and_the_loop_keeps_its_actor(tmp_path, ros):
    running = make_checkpoint(tmp_path / "actor.safetensors", ENV, seed=1)
    good = make_checkpoint(tmp_path / "good.safetensors", ENV, seed=2).read_bytes()
    bad = _bad_messages(tmp_path, running, good)
    probe = ros.probe()
    actions = probe.record(Action, "action")
    observations = probe.record(Observation, "observation")
    diagnostics = probe.record(DiagnosticArray, "/diagnostics")
    actor_pub = probe.node.create_publisher(PolicyMessage, ACTOR_TOPIC, loop_qos.ACTOR_QOS)
    policy = ros.node("policy_node", {"checkpoint": str(running), "actor_topic": ACTOR_TOPIC,
                                      "diagnostics_period": 0.2})
    ros.node("sim_node", {"env_id": ENV, "mode": "lockstep"})
    probe.spin_until(lambda: len(actions) > 20, 60, "answers of the checkpoint's actor")
    probe.spin_until(lambda: actor_pub.get_subscription_count() > 0, 30, "policy_node on the actor topic")
    for n, (msg, reason) in enumerate(bad, start=1):
        answered = len(actions)
        actor_pub.publish(msg)
        probe.spin_until(lambda: policy.log().count(REFUSED) == n, 30, f"refusal {n} ({reason})")
        probe.spin_until(lambda: _diagnostics_values(diagnostics, "/policy_node").get("actors_refused") == str(n),
                         30, f"actors_refused {n} on /diagnostics")
        probe.spin_until(lambda: len(actions) > answered + 20, 30, "answers after the refusal")
        assert {a.policy_version for _, a in actions[answered:]} == {1}, "the running actor stays"
    refusals = [line for line in policy.log().splitlines() if REFUSED in line]
    assert len(refusals) == len(bad) and all(r in line for (_, r), line in zip(bad, refusals)), refusals
    # Without trusted_keys the node says once, at start, that it takes actors from anyone.
    assert policy.log().count("without trusted_keys: actors are taken from anyone on the domain") == 1
    assert "last actor refused" in _diagnostics_values(diagnostics, "/policy_node")["message"]
    # A good actor after them is taken, with the message's version, and answers from the next observation.
    actor_pub.publish(message(good, 9))
    probe.spin_until(lambda: any(a.policy_version == 9 for _, a in actions[-5:]), 30, "answers of version 9")
    probe.spin_until(lambda: _diagnostics_values(diagnostics, "/policy_node").get("actors_taken") == "1", 30,
                     "actors_taken on /diagnostics")
    values = _diagnostics_values(diagnostics, "/policy_node")
    assert values["actors_refused"] == str(len(bad)) and values["last_actor_error"] == "", values
    actors = {1: Policy.load(running), 9: Policy(*load_policy_bytes(good, "test"))}
    assert _assert_each_answer_is_its_versions_action(actions, observations, actors) > 0
    assert "Traceback" not in policy.log()


def test_a_node_with_an_interface_and_no_actor_refuses_bad_and_misfit_actors_and_takes_a_fitting_one(tmp_path, ros):
    """policy_node with an interface file (3 values from /features in, a Twist out at 20 Hz) and
    no checkpoint: a corrupt first message and an actor that does not fit the interface are each
    refused in one ERROR line and counted, the node still waiting; a fitting actor after them
    is taken and commands."""
    interface = tmp_path / "interface.yaml"
    interface.write_text(yaml.safe_dump({
        "observation": [{"topic": "features", "type": "std_msgs/msg/Float64MultiArray", "indices": [0, 1, 2]}],
        "action": {"topic": "cmd_vel", "type": "geometry_msgs/msg/Twist", "fields": ["angular.z"],
                   "low": [-2.0], "high": [2.0]},
        "rate_hz": 20}))
    good = make_checkpoint(tmp_path / "good.safetensors", ENV, seed=3)
    misfit = make_checkpoint(tmp_path / "car.safetensors", "MountainCarContinuous-v0").read_bytes()  # 2 in
    node = ros.node("policy_node", {"actor_topic": ACTOR_TOPIC, "interface": str(interface),
                                    "stats_file": str(tmp_path / "policy.json")})
    probe = ros.probe()
    actor_pub = probe.node.create_publisher(PolicyMessage, ACTOR_TOPIC, loop_qos.ACTOR_QOS)
    features = probe.node.create_publisher(Float64MultiArray, "features", 10)
    twists = probe.record(Twist, "cmd_vel")
    wait_for_log(node, f"waiting for an actor on {ACTOR_TOPIC}", 60)
    probe.spin_until(lambda: actor_pub.get_subscription_count() > 0, 30, "policy_node on the actor topic")
    refusals = [(message(good.read_bytes()[:100], 2), "truncated or corrupt safetensors"),
                (message(misfit, 3, env_id="MountainCarContinuous-v0"),  # the interface's sizes, before parsing
                 "an actor for obs_dim=2, act_dim=1; expected obs_dim=3, act_dim=1")]
    for n, (msg, reason) in enumerate(refusals, start=1):
        actor_pub.publish(msg)
        probe.spin_until(lambda: node.log().count(REFUSED) == n, 30, f"refusal {n} ({reason})")
    errors = [line for line in node.log().splitlines() if "[ERROR]" in line]
    assert len(errors) == 2 and all(f"{REFUSED}, still no actor: answering nothing" in e and r in e
                                    for e, (_, r) in zip(errors, refusals)), errors
    assert node.proc.poll() is None and not twists
    actor_pub.publish(message(good.read_bytes(), 4))
    probe.spin_until(lambda: (features.publish(Float64MultiArray(data=[0.3, -0.2, 0.1])), len(twists) >= 3)[1], 30,
                     "commands of the fitting actor")
    normalised = Policy.load(good).normalised_action(np.array([0.3, -0.2, 0.1], dtype=np.float32))
    assert twists[-1][1].angular.z == pytest.approx(2.0 * float(np.clip(normalised, -1, 1)[0]), abs=1e-6)
    assert node.stop() == 0, node.log()
    stats = read_json(tmp_path / "policy.json")
    assert (stats["actors_refused"], stats["actors_taken"], stats["policy_version"]) == (2, 1, 4), stats
    assert "Traceback" not in node.log()


def _configure_and_activate(probe: Probe, managed: NodeProcess) -> None:
    """The managed policy_node in /managed through its lifecycle's configure and activate."""
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState

    client = probe.node.create_client(ChangeState, "/managed/policy_node/change_state")
    probe.spin_until(client.service_is_ready, 30, "the managed node's change_state")
    for transition in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
        future = client.call_async(ChangeState.Request(transition=Transition(id=transition)))
        probe.spin_until(future.done, 10, "the transition")
        assert future.result().success, managed.log()


def _observe(probe: Probe, publishers: list, seconds: float) -> None:
    """The same observation on each of `publishers` at 20 Hz for `seconds`."""
    for step in range(int(seconds * 20)):
        for pub in publishers:
            msg = Observation(observation=[1.0, 0.0, 0.0], step=step, episode=0)
            msg.header.frame_id = ENV
            pub.publish(msg)
        probe.spin_for(0.05)


def test_trainer_gym_publishes_each_export_to_policy_nodes_started_without_a_checkpoint(tmp_path, ros):
    """Unmanaged and managed (configure succeeds without a checkpoint) policy_nodes answer nothing
    until the first actor, then answer with its version; each message is the file's bytes."""
    probe = ros.probe()
    published = probe.record(PolicyMessage, ACTOR_TOPIC)
    plain = ros.node("policy_node", {"actor_topic": ACTOR_TOPIC, "max_observation_age": 0.0})
    managed = ros.node("policy_node", {"actor_topic": ACTOR_TOPIC, "managed": True, "max_observation_age": 0.0},
                       namespace="/managed")
    answers = {ns: probe.record(Action, f"{ns}/action") for ns in ("", "/managed")}
    observation_pubs = {ns: probe.publisher(Observation, f"{ns}/observation") for ns in ("", "/managed")}
    _configure_and_activate(probe, managed)
    for node in (plain, managed):
        wait_for_log(node, f"waiting for an actor on {ACTOR_TOPIC}", 30)
    # An answer would reach the probe: each node's action publisher (made as it configured) matched.
    for ns in answers:
        probe.spin_until(lambda: probe.matched_publishers(f"{ns}/action") == 1, 30, f"{ns}/action matched")
    observe = functools.partial(_observe, probe, list(observation_pubs.values()))
    observe(1.0)
    assert not answers[""] and not answers["/managed"], "answers before any actor came"
    # None was asked for: a node subscribes to its observations only once an actor came (below).
    assert [pub.get_subscription_count() for pub in observation_pubs.values()] == [0, 0]
    out = tmp_path / "run"
    trainer = _trainer(ros, tmp_path, "trainer.log", "gym", "--env", ENV, "--steps", "1500", "--eval-every", "500",
                       "--eval-episodes", "1", "--threads", "1", "--no-progress", "--out", str(out),
                       "--publish-actor", ACTOR_TOPIC)
    probe.spin_until(lambda: (observe(0.2), trainer.poll() is not None)[1], 200, "the trainer's end")
    assert trainer.returncode == 0, (tmp_path / "trainer.log").read_text()
    observe(1.0)
    assert [pub.get_subscription_count() for pub in observation_pubs.values()] == [1, 1]  # the same publishers
    # Every export from the one the probe matched on: a subscriber matched late (a loaded machine
    # can find the trainer after its first two exports, 150 ms apart) gets the newest at once
    # (transient local, depth 1), then each one after.
    versions = [m.version for _, m in published]
    assert versions and versions == list(range(versions[0], 4)), versions
    last = published[-1][1]
    assert bytes(last.data) == (out / "actor.safetensors").read_bytes()  # exactly the file written
    assert last.sha256 == hashlib.sha256(bytes(last.data)).hexdigest() and last.env_id == ENV
    for ns, node in (("", plain), ("/managed", managed)):
        assert _versions_taken(node)[-1] == 3, node.log()
        assert answers[ns] and answers[ns][-1][1].policy_version == 3
        assert "Traceback" not in node.log()
    trainer_log = (tmp_path / "trainer.log").read_text()
    assert f"publishing each exported actor on {ACTOR_TOPIC}" in trainer_log
    assert trainer_log.count("unsigned (no --signing-key)") == 1, trainer_log  # said once, not per export


def test_bad_actor_topic_names_are_one_line_and_exit_2(tmp_path, ros, trainer):
    result = trainer("gym", "--env", ENV, "--steps", "10", "--out", str(tmp_path / "run"),
                     "--publish-actor", "bad name")
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
    assert result.stderr.strip().splitlines() == [
        "trainer: error: --publish-actor 'bad name' is not a topic name: topic name must not contain characters "
        "other than alphanumerics, '_', '~', '{', or '}'"]
    assert not (tmp_path / "run").exists()
    node = ros.node("policy_node", {"actor_topic": "/a//b"})
    assert node.wait(60) == 2, node.log()
    assert "actor_topic '/a//b' is not a topic name" in node.log() and "Traceback" not in node.log()


class Fleet:
    """Loops /robot1 (recorded into bags/, which the trainer watches) and /robot2, each a realtime
    sim_node and a policy_node started without a checkpoint, taking actors on ACTOR_TOPIC."""

    def __init__(self, ros, tmp: Path):
        self.ros, self.tmp = ros, tmp
        self.bags, self.out = tmp / "bags", tmp / "run"
        self.bags.mkdir()
        self.probe: Probe = ros.probe()
        self.actions = {ns: self.probe.record(Action, f"{ns}/action") for ns in ("/robot1", "/robot2")}
        self.policies = {ns: self.policy(ns) for ns in ("/robot1", "/robot2")}
        self.sims = {ns: ros.node("sim_node", {"env_id": ENV, "rate_hz": 100.0}, namespace=ns)
                     for ns in ("/robot1", "/robot2")}
        ros.node("recorder", {"output": str(self.bags / "robot1"), "max_file_duration": 1.0, "flush_period": 0.3},
                 namespace="/robot1")
        for node in self.policies.values():
            wait_for_log(node, f"waiting for an actor on {ACTOR_TOPIC}", 60)

    def policy(self, namespace: str, **params) -> NodeProcess:
        return self.ros.node("policy_node", {"actor_topic": ACTOR_TOPIC, "exploration": "gaussian",
                                             "exploration_sigma": 0.3, **params}, namespace=namespace)

    def trainer(self, log_name: str, *extra: str, updates: int = 100_000, max_updates_per_transition: float = 0.5):
        return _trainer(self.ros, self.tmp, log_name, "bags", "--watch", str(self.bags), "--env", ENV,
                        "--out", str(self.out), "--updates", str(updates), "--export-every", str(EXPORT_EVERY),
                        "--log-every", "50", "--max-updates-per-transition", str(max_updates_per_transition),
                        "--batch-size", "64", "--learning-starts", "64", "--poll-every", "0.3", "--threads", "1",
                        "--no-progress", "--publish-actor", ACTOR_TOPIC, *extra)

    def versions(self, namespace: str, since: int = 0) -> list[int]:
        return [a.policy_version for _, a in self.actions[namespace][since:]]

    def wait_for_version(self, namespace: str, version: int, timeout: float = 60) -> None:
        self.probe.spin_until(lambda: max(self.versions(namespace), default=0) >= version, timeout,
                              f"answers of version {version} at {namespace}")

    def versions_answered_next(self, namespace: str, count: int = 100) -> set[int]:
        """The versions of `namespace`'s next `count` answers."""
        since = len(self.actions[namespace])
        self.probe.spin_until(lambda: len(self.actions[namespace]) >= since + count, 30, f"answers at {namespace}")
        return set(self.versions(namespace, since))


EXPORT_EVERY = 50
FIRST_UPDATES = 200  # the first trainer exports versions 1 (at its start) to 5 (at update 200), then ends


def answers_to_the_probe(fleet: Fleet, namespace: str) -> list:
    """A loop without a sim: the probe sends `namespace` observations until 10 are answered."""
    answers = fleet.probe.record(Action, f"{namespace}/action")
    observations = fleet.probe.publisher(Observation, f"{namespace}/observation")
    step = 0
    while len(answers) < 10:
        assert step < 600, f"{namespace} answered {len(answers)} of {step} observations"
        msg = Observation(observation=[1.0, 0.0, 0.0], step=step, episode=0)
        msg.header.frame_id = ENV
        observations.publish(msg)
        fleet.probe.spin_for(0.05)
        step += 1
    return [a for _, a in answers]


def test_a_fleet_takes_each_version_late_joiners_the_newest_and_outlives_its_trainers(tmp_path, ros):
    fleet = Fleet(ros, tmp_path)
    first = fleet.trainer("trainer.log", updates=FIRST_UPDATES)
    fleet.probe.spin_until(lambda: first.poll() is not None, 200, f"the first trainer's end ({FIRST_UPDATES} updates)")
    assert first.returncode == 0, (tmp_path / "trainer.log").read_text()
    last = _file_version(fleet.out / "actor.safetensors")
    assert last == 1 + FIRST_UPDATES // EXPORT_EVERY
    # Every loop answered with each new version it took, through at least three, up to the last.
    for ns, node in fleet.policies.items():
        fleet.wait_for_version(ns, last)
        taken = _versions_taken(node)
        assert taken[0] == 1 and taken == sorted(taken) and len(taken) >= 3 and taken[-1] == last, (ns, taken)
        assert fleet.versions(ns) == sorted(fleet.versions(ns)), ns
    # The trainer gone, every loop keeps its last actor: robot2 goes on answering with it.
    assert fleet.versions_answered_next("/robot2") == {last}
    # A trainer resumed from the checkpoint exports (and publishes) at once, a version after the
    # last, and every policy_node takes it. Allowed 0.001 updates a transition, it makes no update
    # (it is at 200), so no export after: a policy_node started now gets that one, and only it.
    resumed = fleet.trainer("resumed.log", "--resume", str(fleet.out / "checkpoint.safetensors"),
                            max_updates_per_transition=0.001)
    for ns in fleet.actions:
        fleet.wait_for_version(ns, last + 1, timeout=120)
    late = fleet.policy("/robot3", max_observation_age=0.0)
    assert {a.policy_version for a in answers_to_the_probe(fleet, "/robot3")} == {last + 1}
    assert _versions_taken(late) == [last + 1], late.log()
    # The trainer killed: every policy_node keeps its actor, and robot2 goes on answering with it.
    resumed.send_signal(signal.SIGKILL)
    resumed.wait()
    assert fleet.versions_answered_next("/robot2") == {last + 1}
    for node in (*fleet.policies.values(), late):
        assert node.proc.poll() is None and _versions_taken(node)[-1] == last + 1, node.log()
        assert REFUSED not in node.log() and "Traceback" not in node.log()
    assert _file_version(fleet.out / "actor.safetensors") == last + 1
