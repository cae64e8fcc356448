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

import pytest

from helpers.bags_support import reacher_bag
from ddpg_ros.bags import load_transitions
from ddpg_ros.ddpg.checkpoint import load_policy
from helpers.ros_testing import new_domain
from helpers.recording_support import joinable_steps, read_with_mcap, wait_for_files, wait_for_log
from helpers.ros_testing import ROOT, NodeProcess, make_checkpoint, read_json

pytestmark = pytest.mark.timeout(240)

SMALL = ["--threads", "1", "--no-progress", "--batch-size", "32", "--hidden", "32", "32"]


def trainer_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "trainer.cli", *args]


def test_recorder_sigkilled_trainer_ingests_the_readable_part_and_reports_the_cut(tmp_path):
    domain = new_domain()
    ckpt = make_checkpoint(tmp_path / "actor.safetensors", "Pendulum-v1")
    bag = tmp_path / "bag"
    sim = NodeProcess("sim_node", domain, tmp_path, {"env_id": "Pendulum-v1", "mode": "realtime", "rate_hz": 100.0,
                                                     "max_episode_steps": 100})
    recorder = NodeProcess("recorder", domain, tmp_path, {"output": str(bag), "flush_period": 0.5,
                                                          "max_file_duration": 1.5})
    policy = None
    try:
        wait_for_log(recorder, "observation: publisher matched", 60)
        policy = NodeProcess("policy_node", domain, tmp_path, {"checkpoint": str(ckpt)})
        wait_for_log(recorder, "action: publisher matched", 60)
        # Four files: three finished (1.5 s each) and one being written when the kill lands.
        wait_for_files(bag, 4, 60)
        recorder.proc.send_signal(signal.SIGKILL)
        assert recorder.wait(10) == -signal.SIGKILL
    finally:
        for node in (sim, policy, recorder):
            if node is not None:
                node.stop()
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


def test_trainer_killed_mid_export_policy_never_loads_a_half_written_actor_and_trainer_resumes(tmp_path):
    """An export every 5 updates of a tiny net: the trainer spends most of its time writing
    files, so SIGKILLs at random moments land in the middle of exports."""
    bag = reacher_bag(tmp_path / "bag")
    out = tmp_path / "run"
    actor, training = out / "actor.safetensors", out / "checkpoint.safetensors"
    common = ["--env", "Reacher-v5", "--export-every", "5", "--log-every", "50", "--out", str(out), *SMALL]
    rng = random.Random(0)
    logs = []

    def start(*extra: str) -> subprocess.Popen:
        log = open(tmp_path / f"trainer{len(logs)}.log", "w")
        logs.append(log)
        return subprocess.Popen(trainer_cmd("bags", str(bag), "--updates", "1000000", *common, *extra),
                                cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                                env={**os.environ, "PYTHONUNBUFFERED": "1"})  # a SIGKILL keeps what it printed

    domain = new_domain()
    trainer = start()
    policy = None
    steps_at_kill, mid_export = [], 0
    try:
        end = time.monotonic() + 120
        while not actor.exists():
            assert trainer.poll() is None and time.monotonic() < end, (tmp_path / "trainer0.log").read_text()
            time.sleep(0.05)
        policy = NodeProcess("policy_node", domain, tmp_path, {
            "checkpoint": str(actor), "watch_period": 0.02, "stats_file": str(tmp_path / "policy.json")})
        wait_for_log(policy, "loaded", 60)
        for kill in range(3):
            # Once this trainer has exported a while, kill it the moment its next export has
            # begun: the atomic write's temporary exists (still there after the kill: the kill
            # landed before the rename).
            end = time.monotonic() + 120
            log = tmp_path / f"trainer{kill}.log"
            while kill and "resumed" not in log.read_text():  # a resumed run is under way
                assert trainer.poll() is None and time.monotonic() < end, log.read_text()
                time.sleep(0.02)
            time.sleep(rng.uniform(0.2, 1.0))
            left_before = set(out.glob(TEMPORARY))  # by earlier kills
            while not set(out.glob(TEMPORARY)) - left_before:
                assert trainer.poll() is None and time.monotonic() < end, \
                    (tmp_path / f"trainer{kill}.log").read_text()
            trainer.send_signal(signal.SIGKILL)
            trainer.wait(10)
            mid_export += bool(set(out.glob(TEMPORARY)) - left_before)
            steps_at_kill.append(load_policy(actor)[1].step)  # the file in place is always whole
            # The last resume runs to its time limit and ends cleanly, exporting once more.
            trainer = start("--resume", str(training), *(["--time-limit", "3"] if kill == 2 else []))
        assert trainer.wait(120) == 0, (tmp_path / f"trainer{len(logs) - 1}.log").read_text()
        time.sleep(0.5)  # policy_node picks up the last export
    finally:
        if trainer.poll() is None:
            trainer.kill()
            trainer.wait()
        for log in logs:
            log.close()
        code = policy.stop() if policy is not None else None
    assert code == 0, policy.log()
    stats = read_json(tmp_path / "policy.json")
    assert mid_export >= 1, "no kill landed inside an export"
    # Many reloads while the trainer was being killed, not one of them of a broken file.
    assert stats["reloads"] >= 8, stats
    assert stats["reload_failures"] == 0 and not stats["last_reload_error"], stats
    assert "reload failed" not in policy.log()
    # Each resume went on from the last checkpoint: the exported actor's step only grows.
    final_step = load_policy(actor)[1].step
    assert steps_at_kill == sorted(steps_at_kill) and final_step > steps_at_kill[-1] > 0, (steps_at_kill, final_step)
    for i in range(1, len(logs)):
        assert "resumed" in (tmp_path / f"trainer{i}.log").read_text()
