"""Faults of the data path, with real processes: the recorder SIGKILLed mid-run (the trainer
learns from what is readable and says the bag was cut), and the trainer SIGKILLed again
and again while it exports actors (policy_node never loads a half-written one; the trainer
resumes from its last checkpoint)."""

from __future__ import annotations

import os
import random
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ddpg_ros.bags import load_transitions
from ddpg_ros.ddpg.checkpoint import load_policy
from helpers.bags_support import reacher_bag
from helpers.recording_support import joinable_steps, read_with_mcap, wait_for_files, wait_for_log
from helpers.ros_testing import ROOT, RosProcesses, make_checkpoint, read_json

pytestmark = pytest.mark.timeout(240)

SMALL = ["--threads", "1", "--no-progress", "--batch-size", "32", "--hidden", "32", "32"]


def trainer_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "trainer.cli", *args]


def test_recorder_sigkilled_trainer_ingests_the_readable_part_and_reports_the_cut(tmp_path, ros):
    ckpt = make_checkpoint(tmp_path / "actor.safetensors", "Pendulum-v1")
    bag = tmp_path / "bag"
    sim = ros.node("sim_node", {"env_id": "Pendulum-v1", "mode": "realtime", "rate_hz": 100.0,
                                "max_episode_steps": 100})
    recorder = ros.node("recorder", {"output": str(bag), "flush_period": 0.5, "max_file_duration": 1.5})
    wait_for_log(recorder, "observation: publisher matched", 60)
    policy = ros.node("policy_node", {"checkpoint": str(ckpt)})
    wait_for_log(recorder, "action: publisher matched", 60)
    # Four files: three finished (1.5 s each) and one being written when the kill lands.
    wait_for_files(bag, 4, 60)
    recorder.proc.send_signal(signal.SIGKILL)
    assert recorder.wait(10) == -signal.SIGKILL
    sim.stop()
    policy.stop()  # the trainer below has the machine to itself
    files = sorted(bag.glob("*.mcap"), key=lambda p: int(p.stem.rsplit("_", 1)[1]))
    readable = read_with_mcap(bag)  # an independent reader: what the files hold
    # The finished files are complete: only the one the kill cut can end in an error.
    assert all(e.startswith(files[-1].name) for e in readable.get("__errors__", [])), readable["__errors__"]
    transitions, stats = load_transitions([bag])
    # How many observations the policy answered in time depends on the machine's load; the
    # ingest must find exactly the transitions the independent reader's messages join into.
    joinable = joinable_steps(readable)
    assert joinable, readable.get("__errors__")
    assert sorted(zip(transitions.episode.tolist(), transitions.step.tolist())) == sorted(joinable), stats.summary()

    out = tmp_path / "run"
    result = subprocess.run(trainer_cmd("bags", str(bag), "--updates", "40", "--out", str(out), *SMALL),
                            cwd=ROOT, capture_output=True, text=True, timeout=180)
    text = result.stdout + result.stderr
    assert result.returncode == 0, text
    assert "truncated" in text, text  # the cut is reported ...
    used = int(re.search(r"after \d+ updates on (\d+) transitions", text).group(1))
    assert used == len(transitions), (used, len(transitions))  # ... and everything before it used
    assert (out / "actor.safetensors").exists()


TEMPORARY = ".actor.safetensors.*.tmp"  # ddpg_ros.atomic's temporary, renamed over the actor when whole


def start_trainer(ros: RosProcesses, bag: Path, out: Path, run: int, *extra: str) -> subprocess.Popen:
    """`trainer bags` exporting every 5 updates, its output in trainer{run}.log."""
    return ros.process(
        trainer_cmd("bags", str(bag), "--updates", "1000000", "--env", "Reacher-v5", "--export-every", "5",
                    "--log-every", "50", "--out", str(out), *SMALL, *extra),
        ros.tmp / f"trainer{run}.log", cwd=ROOT,
        env={**os.environ, "PYTHONUNBUFFERED": "1"})  # a SIGKILL keeps what it printed


def kill_once_an_export_has_begun(trainer: subprocess.Popen, log: Path, out: Path, resumed: bool,
                                  rng: random.Random) -> bool:
    """Once this trainer has exported a while (and, if `resumed`, has said it resumed), kill it
    the moment its next export has begun: whether the atomic write's temporary was still there
    after the kill (the kill landed before the rename)."""
    end = time.monotonic() + 120
    while resumed and "resumed" not in log.read_text():  # a resumed run is under way
        assert trainer.poll() is None and time.monotonic() < end, log.read_text()
        time.sleep(0.02)
    time.sleep(rng.uniform(0.2, 1.0))
    left_before = set(out.glob(TEMPORARY))  # by earlier kills
    while not set(out.glob(TEMPORARY)) - left_before:
        assert trainer.poll() is None and time.monotonic() < end, log.read_text()
    trainer.send_signal(signal.SIGKILL)
    trainer.wait(10)
    return bool(set(out.glob(TEMPORARY)) - left_before)


def test_trainer_killed_mid_export_policy_never_loads_a_half_written_actor_and_trainer_resumes(tmp_path, ros):
    """An export every 5 updates of a tiny net: the trainer spends most of its time writing
    files, so SIGKILLs at random moments land in the middle of exports."""
    bag = reacher_bag(tmp_path / "bag")
    out = tmp_path / "run"
    actor, training = out / "actor.safetensors", out / "checkpoint.safetensors"
    rng = random.Random(0)
    trainer = start_trainer(ros, bag, out, 0)
    end = time.monotonic() + 120
    while not actor.exists():
        assert trainer.poll() is None and time.monotonic() < end, (tmp_path / "trainer0.log").read_text()
        time.sleep(0.05)
    policy = ros.node("policy_node", {
        "checkpoint": str(actor), "watch_period": 0.02, "stats_file": str(tmp_path / "policy.json")})
    wait_for_log(policy, "loaded", 60)
    steps_at_kill, mid_export = [], 0
    for kill in range(3):
        mid_export += kill_once_an_export_has_begun(trainer, tmp_path / f"trainer{kill}.log", out, kill > 0, rng)
        steps_at_kill.append(load_policy(actor)[1].step)  # the file in place is always whole
        # The last resume runs to its time limit and ends cleanly, exporting once more.
        trainer = start_trainer(ros, bag, out, kill + 1, "--resume", str(training),
                                *(["--time-limit", "3"] if kill == 2 else []))
    assert trainer.wait(120) == 0, (tmp_path / "trainer3.log").read_text()
    time.sleep(0.5)  # policy_node picks up the last export
    assert policy.stop() == 0, policy.log()
    stats = read_json(tmp_path / "policy.json")
    assert mid_export >= 1, "no kill landed inside an export"
    # Many reloads while the trainer was being killed, not one of them of a broken file.
    assert stats["reloads"] >= 8, stats
    assert stats["reload_failures"] == 0 and not stats["last_reload_error"], stats
    assert "reload failed" not in policy.log()
    # Each resume went on from the last checkpoint: the exported actor's step only grows.
    final_step = load_policy(actor)[1].step
    assert steps_at_kill == sorted(steps_at_kill) and final_step > steps_at_kill[-1] > 0, (steps_at_kill, final_step)
    for i in range(1, 4):
        assert "resumed" in (tmp_path / f"trainer{i}.log").read_text()
