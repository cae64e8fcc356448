"""`trainer bags` as a user runs it: from bags the real loop recorded, the actor-learner loop
with --watch and policy_node hot-reloading, bad bags, --resume and bad arguments."""

from __future__ import annotations

import csv
import os
import re
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from helpers.bags_support import Episode, make_loop, reacher_bag, typestore, write_loop
from ddpg_ros.ddpg.agent import DDPGAgent
from ddpg_ros.bags import BagWriter, load_transitions
from ddpg_ros.ddpg.checkpoint import load_policy
from ddpg_ros.ddpg.config import make_config
from helpers.recording_support import record_loop, wait_for_log
from helpers.ros_testing import ROOT, read_json
from trainer.evaluation import random_policy_return

pytestmark = pytest.mark.timeout(300)

SMALL = ["--threads", "1", "--no-progress"]


def _stats(out: Path) -> list[dict]:
    with (out / "train_stats.csv").open() as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def test_learns_from_a_bag_the_real_loop_recorded(tmp_path, trainer, ros):
    (tmp_path / "rec").mkdir()
    loop = record_loop(ros, tmp_path / "rec", env_id="Pendulum-v1", steps=3000, max_episode_steps=200,
                       exploration="gaussian", sigma=0.5)
    assert loop.recorder_exit == 0
    out = tmp_path / "run"
    result = trainer("bags", str(loop.bag), "--updates", "4000", "--log-every", "500", "--eval-every", "500",
                     "--eval-episodes", "10", "--out", str(out), *SMALL)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "3000 transitions; episodes: 0 terminated, 15 truncated" in result.stdout
    assert re.search(r"stopped \(updates\) after 4000 updates on 3000 transitions", result.stdout)

    rows = _stats(out)
    assert [int(r["update"]) for r in rows] == list(range(500, 4001, 500))
    transitions, _ = load_transitions([loop.bag])
    # The critic fits the recorded data: its TD error ends far below the rewards' own variance
    # (a misjoined reward, next state or action scale would leave it near that variance).
    assert rows[-1]["critic_loss"] < 0.1 * float(np.var(transitions.rewards))
    # Pendulum's rewards are all <= 0: Q of the data's states goes down from ~0 as it learns.
    assert rows[-1]["q_mean"] < rows[0]["q_mean"] < 0 and rows[-1]["q_mean"] < -10

    actor, meta = load_policy(out / "actor.safetensors")
    assert meta.env_id == "Pendulum-v1" and meta.step == 4000 and meta.action_high == [2.0]
    initial = DDPGAgent(3, 1, make_config("modern"), seed=0).actor
    changed = [not torch.equal(a, b) for a, b in zip(actor.state_dict().values(), initial.state_dict().values())]
    assert all(changed)
    assert (out / "checkpoint.safetensors").exists() and (out / "learning_curve.png").exists()
    with (out / "learning_curve.csv").open() as f:
        curve = list(csv.DictReader(f))
    assert [int(r["step"]) for r in curve] == [0] + [3000] * 8  # the initial actor, then every 500 updates
    # It learned: the best evaluation beats random actions by a wide margin (measured: the
    # initial actor -1301, random -1225, the best of these -367 at update 3000).
    best, random_return = max(float(r["eval_return_mean"]) for r in curve), random_policy_return("Pendulum-v1")
    assert best >= random_return + 300, (best, random_return, [r["eval_return_mean"] for r in curve])


def test_watch_closes_the_loop_policy_node_reloads_each_export(tmp_path, ros):
    """trainer bags --watch beside a live loop: it reads the recorder's split files as they come,
    and policy_node reloads the actors it exports, which then act in the recorded data."""
    bags, out = tmp_path / "bags", tmp_path / "run"
    bags.mkdir()
    trainer = ros.process(
        [sys.executable, "-m", "trainer.cli", "bags", "--watch", str(bags), "--env", "Pendulum-v1", "--out", str(out),
         "--updates", "1200", "--export-every", "200", "--log-every", "200", "--max-updates-per-transition", "0.5",
         "--learning-starts", "500", "--poll-every", "0.3", *SMALL],
        tmp_path / "trainer.log", cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    end = time.monotonic() + 60
    while not (out / "actor.safetensors").exists():
        assert trainer.poll() is None and time.monotonic() < end, (tmp_path / "trainer.log").read_text()
        time.sleep(0.1)
    sim = ros.node("sim_node", {"env_id": "Pendulum-v1", "mode": "lockstep"})
    recorder = ros.node("recorder", {"output": str(bags / "loop"), "max_file_duration": 1.0, "flush_period": 0.3})
    policy = ros.node("policy_node", {
        "checkpoint": str(out / "actor.safetensors"), "exploration": "gaussian", "exploration_sigma": 0.3,
        "watch_period": 0.2, "stats_file": str(tmp_path / "policy.json")})
    wait_for_log(recorder, "/observation: publisher matched", 60)
    assert trainer.wait(200) == 0, (tmp_path / "trainer.log").read_text()
    for node in (sim, recorder, policy):
        node.stop()
    text = (tmp_path / "trainer.log").read_text()
    assert "stopped (updates) after 1200 updates" in text, text
    policy_stats = read_json(tmp_path / "policy.json")
    assert policy_stats["reloads"] >= 2 and policy_stats["reload_failures"] == 0, policy_stats
    assert len(list((bags / "loop").glob("*.mcap"))) >= 2
    rows = _stats(out)
    data = [r["transitions"] for r in rows]
    assert data == sorted(data) and data[0] < data[-1], data  # ingested while training
    assert all(r["update"] <= 0.5 * r["transitions"] for r in rows)
    transitions, stats = load_transitions([bags / "loop"])
    # Actions from reloaded actors (policy_version > 1) were recorded: the loop is closed.
    assert int(transitions.policy_version.max()) >= 2
    assert stats.join.dropped_observations == 0


def _garble_second_chunk(mcap: Path) -> None:
    """Flip bytes inside the second chunk record (opcode 6) of an .mcap file."""
    data = bytearray(mcap.read_bytes())
    pos, chunks = 8, []
    while pos < len(data) and data[pos] != 0x0F:  # up to the footer
        op, length = data[pos], int.from_bytes(data[pos + 1:pos + 9], "little")
        if op == 6:
            chunks.append(pos)
        pos += 9 + length
    for i in range(chunks[1] + 80, chunks[1] + 120):
        data[i] ^= 0x5A
    mcap.write_bytes(bytes(data))


def _foreign_bag(path: Path) -> Path:
    store = typestore()
    String = store.types["std_msgs/msg/String"]
    with BagWriter(path) as writer:
        for i in range(50):
            writer.write("/chatter", "std_msgs/msg/String",
                         bytes(store.serialize_cdr(String(data=f"hello {i}"), "std_msgs/msg/String")), 10**9 + i)
    return path


def test_bad_bags_are_skipped_with_a_message_and_the_valid_ones_used(tmp_path, trainer):
    good = reacher_bag(tmp_path / "good")
    cut = reacher_bag(tmp_path / "cut")
    cut_file = next(cut.glob("*.mcap"))
    data = cut_file.read_bytes()
    cut_file.write_bytes(data[: len(data) // 2])
    flipped = reacher_bag(tmp_path / "flipped")
    _garble_second_chunk(next(flipped.glob("*.mcap")))
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(os.urandom(5000))
    foreign = _foreign_bag(tmp_path / "foreign")
    out = tmp_path / "run"
    result = trainer("bags", str(good), str(cut), str(flipped), str(garbage), str(foreign), "--env", "Reacher-v5",
                     "--updates", "40", "--log-every", "20", "--batch-size", "32", "--hidden", "32", "32",
                     "--out", str(out), *SMALL)
    assert result.returncode == 0, result.stdout + result.stderr
    skipped = [line for line in result.stdout.splitlines() if line.startswith("trainer: skipped:")]
    assert any(str(garbage) in line for line in skipped), skipped
    assert any(str(foreign) in line and "no ddpg_ros_msgs Observation/Action topics" in line for line in skipped)
    assert any(str(cut) in line and "truncated" in line for line in skipped), skipped
    assert any(str(flipped) in line and "chunk skipped" in line for line in skipped), skipped
    assert not any(str(bad) in result.stderr for bad in (cut, flipped, garbage, foreign))  # once, on stdout
    used = int(re.search(r"(\d+) transitions; episodes", result.stdout).group(1))
    assert 1200 < used < 1800  # all of the good bag, the chunks before the cut, all chunks but one
    assert "after 40 updates on" in result.stdout
    assert load_policy(out / "actor.safetensors")[1].env_id == "Reacher-v5"

    # Nothing usable at all: an error before anything is written.
    nothing = tmp_path / "nothing"
    result = trainer("bags", str(garbage), str(foreign), "--env", "Reacher-v5", "--out", str(nothing), *SMALL)
    assert result.returncode == 2
    assert "trainer: error: 0 usable transitions" in result.stderr and str(garbage) in result.stderr
    assert not nothing.exists()


def test_resume_continues_updates_and_statistics(tmp_path, trainer):
    bag = reacher_bag(tmp_path / "good")
    out = tmp_path / "run"
    common = ["--env", "Reacher-v5", "--log-every", "25", "--batch-size", "32", "--hidden", "32", "32",
              "--out", str(out), *SMALL]
    assert trainer("bags", str(bag), "--updates", "50", *common).returncode == 0
    again = trainer("bags", str(bag), "--updates", "50", *common)
    assert again.returncode == 2 and "already holds a run" in again.stderr
    result = trainer("bags", str(bag), "--updates", "100", "--resume", str(out / "checkpoint.safetensors"), *common)
    assert result.returncode == 0, result.stderr
    assert [int(r["update"]) for r in _stats(out)] == [25, 50, 75, 100]
    assert load_policy(out / "actor.safetensors")[1].step == 100


def test_output_that_is_not_a_terminal_gets_the_statistics_as_lines_and_no_progress_bar(tmp_path, trainer):
    # No --no-progress: the output goes into strings, not a terminal, as into a log file.
    bag = reacher_bag(tmp_path / "good", episodes=1, length=100)
    result = trainer("bags", str(bag), "--env", "Reacher-v5", "--updates", "50", "--log-every", "25",
                     "--batch-size", "32", "--hidden", "32", "32", "--threads", "1", "--out", str(tmp_path / "run"))
    assert result.returncode == 0, result.stdout + result.stderr
    assert "\r" not in result.stdout + result.stderr
    logged = [line.split()[1] for line in result.stdout.splitlines() if line.startswith("update ")]
    assert logged == ["25", "50"], result.stdout


def test_resume_from_a_bad_or_mis_shaped_checkpoint_fails_clearly_and_keeps_the_run(tmp_path, trainer):
    bag = reacher_bag(tmp_path / "good", episodes=1, length=100)
    out = tmp_path / "run"
    common = ["--env", "Reacher-v5", "--batch-size", "32", "--hidden", "32", "32", "--out", str(out), *SMALL]
    assert trainer("bags", str(bag), "--updates", "20", *common).returncode == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    data = (out / "checkpoint.safetensors").read_bytes()
    cut = tmp_path / "cut.safetensors"
    cut.write_bytes(data[: len(data) // 2])
    other = tmp_path / "pendulum"  # a training checkpoint for obs 3 / act 1, not Reacher's 10 / 2
    assert trainer("gym", "--env", "Pendulum-v1", "--steps", "300", "--learning-starts", "200", "--hidden", "32",
                   "32", "--batch-size", "32", "--eval-every", "300", "--eval-episodes", "1", "--out", str(other),
                   "--no-progress").returncode == 0
    for path, message in ((cut, "truncated or corrupt"), (out / "actor.safetensors", "expected 'ddpg_ros.training'"),
                          (other / "checkpoint.safetensors", "was trained on Pendulum-v1, the bags / --env are Reacher-v5")):
        result = trainer("bags", str(bag), "--updates", "40", "--resume", str(path), *common)
        assert result.returncode == 2, result.stdout + result.stderr
        assert message in result.stderr and "Traceback" not in result.stderr, result.stderr
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


@pytest.mark.parametrize("args, message", [
    ([], "give bag PATHs to train from, or --watch DIR"),
    (["/no/such/bag"], "no such bag: /no/such/bag"),
    (["--watch", "WATCH"], "holds no data yet: name the env with --env"),
    (["BAG", "--env", "NoSuchEnv-v0"], "cannot make gymnasium env 'NoSuchEnv-v0'"),
    (["BAG", "--env", "Pendulum-v1"], "obs dim 10 / act dim 2, Pendulum-v1 has 3 / 1"),
    (["BAG", "--updates", "0"], "--updates must be at least 1"),
])
def test_bad_arguments_fail_clearly_and_write_nothing(tmp_path, trainer, args, message):
    bag = reacher_bag(tmp_path / "good", episodes=1, length=100)
    (tmp_path / "watch").mkdir()
    args = [str(bag) if a == "BAG" else str(tmp_path / "watch") if a == "WATCH" else a for a in args]
    out = tmp_path / "run"
    result = trainer("bags", *args, "--out", str(out), *SMALL)
    assert result.returncode == 2, result.stdout + result.stderr
    assert message in result.stderr
    assert not out.exists()


def test_recorded_env_unit_actions_are_normalised_into_the_agents_range(tmp_path):
    # Pendulum's sizes (obs 3, act 1) and bounds (+-2): a recorded action of -1.5 N m is the
    # agent's -0.75, and one beyond the bounds is clipped to -1. HalfCheetah (+-1) cannot tell.
    from helpers.bags_support import act_value
    from trainer.bags_loop import BagsTrainer
    from trainer.run_options import BagsRunOptions

    loop = make_loop([Episode(50), Episode(50), Episode(50)], act_dim=1)
    with BagWriter(tmp_path / "bag") as writer:
        write_loop(writer, loop)
    run = BagsTrainer([tmp_path / "bag"], tmp_path / "out", make_config("modern"), "Pendulum-v1",
                      BagsRunOptions(updates=1, progress=False))
    assert run.ingest(final=True) == len(loop.expected)
    recorded = np.array([act_value(e, t, 1) for e, t in loop.expected])  # episode 2: -2.0 .. -2.49
    stored = run.replay.actions[:len(recorded)].numpy()
    np.testing.assert_allclose(stored, np.clip(recorded / 2.0, -1.0, 1.0), atol=1e-6)
    assert stored.min() == -1.0 and (np.abs(recorded) > 1.0).any()
