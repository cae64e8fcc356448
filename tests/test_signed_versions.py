"""A learner's versions go on across runs with one key (trainer.signed_versions): a robot keeps
the newest version it took from a key (actor_state) and refuses any not newer, so a second run
that numbered its actors from 1 again was refused until it passed the first run's count. The
count beside the key (NAME.versions.json) moves a new run above it; one that cannot be used is
one line and exit 2 before anything runs."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from ddpg_ros.ddpg.checkpoint import load_policy
from ddpg_ros.errors import OptionError
from ddpg_ros.ros.names import ACTOR_TOPIC
from ddpg_ros.signing import generate_keys, load_signing_key
from helpers.recording_support import wait_for_log
from helpers.ros_testing import ROOT, ros_env
from trainer.signed_versions import FORMAT, SignedVersions, versions_path

pytestmark = pytest.mark.timeout(300)

ENV = "Pendulum-v1"
TAKEN = f"from {ACTOR_TOPIC} (env {ENV}, signed by key"


def test_a_new_run_goes_on_above_the_keys_newest_and_a_resumed_one_where_it_was(tmp_path):
    key_path, _ = generate_keys(tmp_path, "learner")
    key_id = load_signing_key(key_path).key_id
    fresh = SignedVersions(key_path, key_id)
    assert json.loads(versions_path(key_path).read_text()) == {"format": FORMAT, "key_id": key_id, "newest": 0}
    assert [fresh.renumbered(v) for v in (1, 2, 3)] == [1, 2, 3]
    fresh.record(7)
    again = SignedVersions(key_path, key_id)
    assert [again.renumbered(v) for v in (1, 2)] == [8, 9]           # a new run, from 1
    assert [SignedVersions(key_path, key_id).renumbered(v) for v in (8, 9)] == [8, 9]  # --resume after 7
    assert SignedVersions(key_path, key_id).renumbered(12) == 12     # a resumed run already above it


@pytest.mark.parametrize("content, reason", [
    ("{", "not JSON"),
    ('{"format": "ddpg_ros-signed-versions-v1", "key_id": "K", "newest": -1}', "not a version count"),
    ('{"format": "ddpg_ros-signed-versions-v1", "key_id": "K", "newest": true}', "not a version count"),
    ('{"format": "other", "key_id": "K", "newest": 3}', "not a version count"),
    ('[3]', "not a version count"),
    ('{"format": "ddpg_ros-signed-versions-v1", "key_id": "0123456789abcdef", "newest": 3}', "counts key"),
])
def test_a_count_that_cannot_be_used_is_refused_with_its_reason(tmp_path, content, reason):
    key_path, _ = generate_keys(tmp_path, "learner")
    key_id = load_signing_key(key_path).key_id
    versions_path(key_path).write_text(content.replace('"K"', f'"{key_id}"'))
    with pytest.raises(OptionError, match=reason):
        SignedVersions(key_path, key_id)
    assert versions_path(key_path).read_text() == content.replace('"K"', f'"{key_id}"')  # left for the user


def _trainer_run(ros, tmp: Path, name: str, key: Path):
    """A short `trainer gym` publishing an actor every 250 steps, signed with `key`; its exit code and log."""
    env = {**ros_env(ros.domain), "PYTHONPATH": str(ROOT)}
    proc = ros.process([sys.executable, "-m", "trainer.cli", "gym", "--env", ENV, "--steps", "750", "--eval-every",
                        "250", "--eval-episodes", "1", "--learning-starts", "100", "--batch-size", "32",
                        "--threads", "1", "--no-progress", "--out", str(tmp / name), "--publish-actor", ACTOR_TOPIC,
                        "--signing-key", str(key)], tmp / f"{name}.log", cwd=ROOT, env=env)
    return proc.wait(240), (tmp / f"{name}.log").read_text()


def test_a_robot_with_kept_state_takes_a_second_runs_actors_signed_with_the_same_key(tmp_path, ros):
    key_path, pub_path = generate_keys(tmp_path / "keys", "learner")
    node = ros.node("policy_node", {"actor_topic": ACTOR_TOPIC, "trusted_keys": [str(pub_path)],
                                    "actor_state": str(tmp_path / "state.json")})
    wait_for_log(node, f"waiting for an actor on {ACTOR_TOPIC}", 60)
    for run in ("first", "second"):
        code, log = _trainer_run(ros, tmp_path, run, key_path)
        assert code == 0, log
    wait_for_log(node, TAKEN, 60, count=2)
    second_log = (tmp_path / "second.log").read_text()
    assert "versions above 3, the newest this key signed before" in second_log, second_log
    newest = json.loads(versions_path(key_path).read_text())["newest"]
    # The second run's files carry the versions it published: its last actor is 6, after the first's 1-3.
    assert newest == 6 == load_policy(tmp_path / "second" / "actor.safetensors")[1].policy_version
    assert load_policy(tmp_path / "first" / "actor.safetensors")[1].policy_version == 3
    wait_for_log(node, f"policy version 6 {TAKEN}", 60)
    assert "actor refused" not in node.log() and "Traceback" not in node.log()
    assert json.loads((tmp_path / "state.json").read_text())["newest"] == {load_signing_key(key_path).key_id: 6}
