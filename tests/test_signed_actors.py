"""Signed actors (issue 34) between real processes: `trainer gym --publish-actor TOPIC --signing-key
FILE` signs each export, and a policy_node with trusted_keys takes them; an unsigned actor, one of
another key, changed weights re-signed by an untrusted key, a bad signature, changed data under a
good signature, an older version replayed, an oversize actor and crafted 1 kB policy files are each
refused with their reason (an ERROR line, actors_refused, last_actor_error) while the node answers
on with its actor; actor_state keeps the newest version across a restart. Bad key and state files
stop the node at start in one line; hostile state files are refused by the core in-process."""

from __future__ import annotations

import json
import os
import re
import signal
import sys
from pathlib import Path

import pytest
from ddpg_ros_msgs.msg import Action, Observation
from ddpg_ros_msgs.msg import Policy as PolicyMessage
from diagnostic_msgs.msg import DiagnosticArray

from ddpg_ros.errors import ConfigError, UserInputError
from ddpg_ros.ros import loop_qos
from ddpg_ros.ros.names import ACTOR_TOPIC
from ddpg_ros.signing import SigningKey, generate_keys, load_signing_key
from helpers.policy_messages import changed_weights, copy, crafted, message
from helpers.recording_support import wait_for_log
from helpers.ros_testing import ROOT, NodeProcess, Probe, read_json, ros_env
from policy_node.actor_trust import STATE_FORMAT, trust_from_parameters

pytestmark = pytest.mark.timeout(400)

ENV = "Pendulum-v1"  # obs_dim 3, act_dim 1
REFUSED = "actor refused"
MAX_ACTOR_BYTES = 1_000_000  # a 256-256 Pendulum actor is 270 kB; the 768-768 one below 2.4 MB


def _wide_actor(path: Path) -> bytes:
    """A Pendulum actor of 768-768 hidden units: 2.4 MB, a good actor but for its size."""
    import torch

    from ddpg_ros.ddpg.checkpoint import PolicyMeta, save_policy
    from ddpg_ros.ddpg.config import make_config
    from ddpg_ros.ddpg.networks import Actor

    config = make_config("modern", network={"hidden": (768, 768)})
    torch.manual_seed(0)
    save_policy(path, Actor(3, 1, config.network), PolicyMeta(ENV, 3, 1, [-2.0], [2.0], config))
    return path.read_bytes()


class SignedNode:
    """A policy_node with trusted_keys and actor_state, no checkpoint, and a probe that sends it
    actors and observations and reads its answers, log and /diagnostics."""

    def __init__(self, ros, probe: Probe, tmp: Path, pub: Path):
        self.probe = probe
        self.params = {"actor_topic": ACTOR_TOPIC, "trusted_keys": [str(pub)], "actor_state": str(tmp / "state.json"),
                       "max_actor_bytes": MAX_ACTOR_BYTES, "max_observation_age": 0.0, "diagnostics_period": 0.2,
                       "stats_file": str(tmp / "policy.json")}
        self.node: NodeProcess = ros.node("policy_node", self.params)
        self.actions = probe.record(Action, "action")
        self.observations = probe.publisher(Observation, "observation")
        self.diagnostics = probe.record(DiagnosticArray, "/diagnostics")
        self.actor_pub = probe.node.create_publisher(PolicyMessage, ACTOR_TOPIC, loop_qos.ACTOR_QOS)
        self.step = 0

    def answered_version(self) -> int:
        """The policy_version of the answer to the next observation."""
        answered = len(self.actions)
        msg = Observation(observation=[1.0, 0.0, 0.0], step=self.step, episode=0)
        msg.header.frame_id = ENV
        self.step += 1
        self.probe.spin_until(lambda: (self.observations.publish(msg), len(self.actions) > answered)[1], 30,
                              "an answer")
        return self.actions[-1][1].policy_version

    def diagnostics_values(self) -> dict[str, str]:
        for _, array in reversed(self.diagnostics):
            for status in array.status:
                if status.name == "/policy_node: policy":
                    return {kv.key: kv.value for kv in status.values}
        return {}

    def refusals(self) -> list[str]:
        return [line for line in self.node.log().splitlines() if REFUSED in line]

    def assert_refused(self, msg: PolicyMessage, reason: str, answering: int | None) -> None:
        """`msg` refused for `reason` in one ERROR line, counted and shown on /diagnostics, the node
        answering on with version `answering` (None: it has no actor)."""
        n = len(self.refusals()) + 1
        self.actor_pub.publish(msg)
        self.probe.spin_until(lambda: len(self.refusals()) == n, 30, f"refusal {n} ({reason})")
        line = self.refusals()[-1]
        assert "[ERROR]" in line and reason in line, (reason, line)
        assert f"{ACTOR_TOPIC} version {msg.version}" in line, line
        self.probe.spin_until(lambda: self.diagnostics_values().get("actors_refused") == str(n), 30,
                              f"actors_refused {n} on /diagnostics")
        assert reason in self.diagnostics_values()["last_actor_error"]
        if answering is not None:
            assert self.answered_version() == answering, "the running actor stays"

    def assert_taken(self, msg: PolicyMessage) -> None:
        self.actor_pub.publish(msg)
        self.probe.spin_until(lambda: self.answered_version() == msg.version, 30, f"answers of version {msg.version}")


def _trainer(ros, tmp: Path, *args: str):
    env = {**ros_env(ros.domain), "PYTHONPATH": str(ROOT)}
    return ros.process([sys.executable, "-m", "trainer.cli", *args], tmp / "trainer.log", cwd=ROOT, env=env)


def _taken(node: NodeProcess, key: SigningKey) -> list[str]:
    return [line for line in node.log().splitlines() if f"from {ACTOR_TOPIC} (env {ENV}, signed by key {key.key_id}"
            in line]


def _signed_run(ros, tmp: Path, probe: Probe, key_path: Path, node: NodeProcess) -> list[PolicyMessage]:
    """`trainer gym --publish-actor --signing-key KEY` until `node` took two of its actors (however
    long discovery takes on a loaded machine), then a Ctrl-C, on which it evaluates, exports and
    publishes once more and ends: the messages it published, as the probe received them."""
    published = probe.record(PolicyMessage, ACTOR_TOPIC)
    trainer = _trainer(ros, tmp, "gym", "--env", ENV, "--steps", "100000", "--eval-every", "250",
                       "--eval-episodes", "1", "--learning-starts", "100", "--batch-size", "64", "--threads", "1",
                       "--no-progress", "--out", str(tmp / "run"), "--publish-actor", ACTOR_TOPIC,
                       "--signing-key", str(key_path))
    key = load_signing_key(key_path)
    probe.spin_until(lambda: len(_taken(node, key)) >= 2 and published, 120, "two signed actors taken")
    trainer.send_signal(signal.SIGINT)
    probe.spin_until(lambda: trainer.poll() is not None, 60, "the trainer's end")
    log = (tmp / "trainer.log").read_text()
    assert trainer.returncode == 130 and f"signed by key {key.key_id}" in log, log
    probe.spin_for(0.5)  # the last message in flight to the probe
    return [m for _, m in published]


def _forgeries(tmp: Path, last: PolicyMessage, learner: SigningKey, other: SigningKey):
    """(message, the reason it is refused) for each way of sending an actor the learner did not."""
    data = bytes(last.data)
    changed = changed_weights(data)
    newer = last.version + 1
    flipped = bytearray(last.signature)
    flipped[0] ^= 1
    return [
        (message(data, newer), "unsigned, and trusted_keys is set"),
        (message(data, newer, other), f"signed by key {other.key_id}, which is not one of trusted_keys"),
        (message(changed, newer, other, key_id=learner.key_id), f"bad signature for key {learner.key_id}"),
        (copy(last, version=newer), f"bad signature for key {learner.key_id}"),  # its version changed
        (copy(last, signature=bytes(flipped)), f"bad signature for key {learner.key_id}"),
        (copy(last, data=changed), "has sha256"),  # the signature holds: the data is not what it covers
        (message(_wide_actor(tmp / "wide.safetensors"), newer, learner),
         f"bytes of data, more than max_actor_bytes ({MAX_ACTOR_BYTES})"),
    ]


def test_a_signed_trainers_actors_are_taken_and_forged_replayed_oversize_and_crafted_ones_refused(tmp_path, ros):
    learner_key, learner_pub = generate_keys(tmp_path / "keys", "learner")
    other_key, _ = generate_keys(tmp_path / "keys", "other")
    learner, other = load_signing_key(learner_key), load_signing_key(other_key)
    probe = ros.probe()
    signed = SignedNode(ros, probe, tmp_path, learner_pub)
    wait_for_log(signed.node, f"actor_topic {ACTOR_TOPIC}: taking actors signed by key {learner.key_id}", 60)
    wait_for_log(signed.node, f"waiting for an actor on {ACTOR_TOPIC}", 60)
    assert "actors are taken from anyone" not in signed.node.log()
    published = _signed_run(ros, tmp_path, probe, learner_key, signed.node)
    last = published[-1]
    # The node took two; the probe may have matched after the first exports and holds the newest on.
    assert last.key_id == learner.key_id and len(last.signature) == 64
    probe.spin_until(lambda: signed.answered_version() == last.version, 30, f"answers of version {last.version}")
    assert f"policy version {last.version} from" in _taken(signed.node, learner)[-1]
    for msg, reason in _forgeries(tmp_path, last, learner, other):
        signed.assert_refused(msg, reason, last.version)
    for older in (published[0], last):  # a replay of an older one, and of the newest itself
        signed.assert_refused(older, f"is not newer than version {last.version}, the newest taken from key "
                                     f"{learner.key_id}", last.version)
    # A learner's key does not make a crafted policy file safe: each is refused, never the node's end.
    for n, policy in enumerate(crafted(bytes(last.data)), start=last.version + 2):
        assert len(policy) < 1500
        signed.assert_refused(message(policy, n, learner), "", last.version)
    good = message(bytes(last.data), last.version + 10, learner)
    signed.assert_taken(good)
    refused = len(signed.refusals())
    assert signed.node.stop() == 0, signed.node.log()
    stats = read_json(tmp_path / "policy.json")
    assert (stats["actors_refused"], stats["last_actor_error"], stats["last_actor_key_id"]) == \
        (refused, "", learner.key_id), stats
    assert json.loads((tmp_path / "state.json").read_text()) == {"format": STATE_FORMAT,
                                                                  "newest": {learner.key_id: good.version}}
    assert "Traceback" not in signed.node.log()
    _assert_the_newest_version_outlives_a_restart(ros, probe, tmp_path, learner_pub, learner, last, good)


def _assert_the_newest_version_outlives_a_restart(ros, probe, tmp: Path, pub: Path, learner: SigningKey,
                                                  older: PolicyMessage, newest: PolicyMessage) -> None:
    """A policy_node started again on the same actor_state refuses the newest version it took
    (which the probe's transient-local writer hands it again) and an older one, and takes a newer."""
    restarted = SignedNode(ros, probe, tmp, pub)
    reason = f"is not newer than version {newest.version}, the newest taken from key {learner.key_id}"
    probe.spin_until(lambda: len(restarted.refusals()) == 1, 60, "the newest refused again after the restart")
    assert reason in restarted.refusals()[0] and "still no actor: answering nothing" in restarted.refusals()[0]
    restarted.assert_refused(older, reason, None)
    restarted.assert_taken(message(bytes(newest.data), newest.version + 1, learner))
    assert "Traceback" not in restarted.node.log()


def test_bad_key_and_state_files_stop_the_node_at_start_in_one_line(tmp_path, ros):
    _, pub = generate_keys(tmp_path, "learner")
    corrupt = tmp_path / "corrupt.json"
    corrupt.write_text('{"format": "ddpg_ros-actor-state-v1", "newest": {"0123456789abcdef": -1}}')
    cases = [({"trusted_keys": [str(tmp_path / "missing.pub")]}, "trusted key"),
             ({"trusted_keys": [str(tmp_path / "learner.key")]}, "not a PEM public key"),
             ({"trusted_keys": [str(pub)], "actor_state": str(corrupt)}, "version '-1' is no uint64"),
             ({"actor_state": str(tmp_path / "state.json")}, "set trusted_keys too")]
    nodes = [ros.node("policy_node", {"actor_topic": ACTOR_TOPIC, **params}) for params, _ in cases]
    for node, (_, reason) in zip(nodes, cases):
        assert node.wait(60) == 2, node.log()
        fatal = [line for line in node.log().splitlines() if "[FATAL]" in line]
        assert len(fatal) == 1 and reason in fatal[0] and "Traceback" not in node.log(), node.log()
    assert not (tmp_path / "state.json").exists()


@pytest.mark.parametrize("content, reason", [
    (b"[1, 2]", "not a policy_node actor state"),
    (b'{"format": "ddpg_ros-actor-state-v1", "newest": []}', "not a policy_node actor state"),
    (b'{"format": "ddpg_ros-actor-state-v1", "newest": {"0123456789abcdef": Infinity}}', "is no uint64"),
    (b'{"format": "ddpg_ros-actor-state-v1", "newest": {"0123456789abcdef": 18446744073709551616}}', "is no uint64"),
    (b'{"format": "ddpg_ros-actor-state-v1", "newest": {"0123456789abcdef": true}}', "is no uint64"),
    (b'{"format": "ddpg_ros-actor-state-v1", "newest": {"../../etc": 1}}', "is no key id"),
    (b"[" * 50_000, "not JSON"),
    (b"\xff\xfe", "not JSON"),
    (b" " * 70_000, "more than the 65536 allowed"),
])
def test_hostile_state_files_are_refused_with_their_reason(tmp_path, content, reason):
    _, pub = generate_keys(tmp_path, "learner")
    state = tmp_path / "state.json"
    state.write_bytes(content)
    with pytest.raises(UserInputError, match=re.escape(reason)):
        trust_from_parameters([str(pub)], str(state))
    assert state.read_bytes() == content  # nothing lost: the file is the user's to look at


def test_a_state_path_that_is_no_file_is_refused_and_a_new_one_written_at_start(tmp_path):
    _, pub = generate_keys(tmp_path, "learner")
    os.symlink("/dev/zero", tmp_path / "zero.json")
    for path, reason in [("/dev/zero", "not a regular file"), (tmp_path / "zero.json", "not a regular file"),
                         (tmp_path, "not a regular file (a directory)"),
                         (tmp_path / "learner.pub" / "state.json", "cannot write it")]:
        with pytest.raises(UserInputError, match=re.escape(reason)):
            trust_from_parameters([str(pub)], str(path))
    with pytest.raises(ConfigError, match="set trusted_keys too"):
        trust_from_parameters([], str(tmp_path / "state.json"))
    trust = trust_from_parameters([str(pub)], str(tmp_path / "new" / "state.json"))
    assert trust.newest == {} and json.loads((tmp_path / "new" / "state.json").read_text())["newest"] == {}
