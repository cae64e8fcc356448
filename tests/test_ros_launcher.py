"""The pip launcher: starts the loop, forwards SIGINT, fails when a node dies."""

from __future__ import annotations

import os
import re
import signal
import sys
import time

import pytest

from helpers.ros_testing import ROOT, make_checkpoint, ros_env

pytestmark = pytest.mark.timeout(120)
LAUNCHER = os.path.join(os.path.dirname(sys.executable), "launcher")


def start(ros, tmp_path, *args, description: str = "loop.yaml"):
    """The launcher on launch/`description` in `tmp_path`, on the test's domain; it and its log.
    `ros` stops it at the test's end (SIGINT: it stops its nodes), also when the test failed:
    in CI run 28, a fleet left running by a failed test took the CPU of every module after it."""
    proc = ros.process([LAUNCHER, str(ROOT / "launch" / description), *args], tmp_path / "launcher.log",
                       env=ros_env(ros.domain), cwd=tmp_path)
    return proc, lambda: (tmp_path / "launcher.log").read_text()


def child_pids(read_log, count=2, timeout=30) -> dict[str, int]:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        found = dict(re.findall(r"started \S*/(\w+) \(pid (\d+)\)", read_log()))
        if len(found) >= count:
            return {k: int(v) for k, v in found.items()}
        time.sleep(0.1)
    raise AssertionError(read_log())


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie is dead for our purpose; the launcher reaps its children.
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def wait_for(read_log, text, timeout=60):
    end = time.monotonic() + timeout
    while text not in read_log():
        assert time.monotonic() < end, f"{text!r} not in\n{read_log()}"
        time.sleep(0.2)


@pytest.fixture
def checkpoint(tmp_path):
    return make_checkpoint(tmp_path / "actor.safetensors", "Pendulum-v1")  # loop.yaml's env


def test_runs_the_loop_and_exits_zero_when_it_ends(ros, tmp_path, checkpoint):
    # rate_hz=50 and exploration_sigma=1 are integers to YAML: taken for the doubles they set.
    proc, read_log = start(ros, tmp_path, "--namespace", "/launched", "--set", f"policy_node.checkpoint={checkpoint}",
                           "--set", "sim_node.mode=lockstep", "--set", "sim_node.max_steps=150",
                           "--set", "sim_node.rate_hz=50", "--set", "policy_node.exploration_sigma=1")
    assert proc.wait(90) == 0, read_log()
    assert "stopped after 150 steps" in read_log()
    assert "[launched.sim_node]" in read_log() and "rate=50.0 Hz" in read_log()


def test_sigint_stops_every_node_cleanly(ros, tmp_path, checkpoint):
    proc, read_log = start(ros, tmp_path, "--set", f"policy_node.checkpoint={checkpoint}")
    pids = child_pids(read_log)
    wait_for(read_log, "starting the loop")
    proc.send_signal(signal.SIGINT)
    assert proc.wait(30) == 0, read_log()
    assert not any(alive(p) for p in pids.values())
    assert "stopped after" in read_log()  # sim_node shut down through its own handler


def test_a_dying_node_stops_the_rest_and_fails_the_launch(ros, tmp_path, checkpoint):
    proc, read_log = start(ros, tmp_path, "--set", f"policy_node.checkpoint={checkpoint}")
    pids = child_pids(read_log)
    wait_for(read_log, "loaded ")
    os.kill(pids["policy_node"], signal.SIGKILL)
    code = proc.wait(30)
    assert code != 0, read_log()
    assert "policy_node exited with signal SIGKILL" in read_log()
    assert not alive(pids["sim_node"])


@pytest.mark.parametrize("args, text", [
    (["--set", "nosuch.param=1"], "no node named 'nosuch'"),
    (["--set", "sim_node"], "NODE.PARAM=VALUE"),
])
def test_bad_overrides_are_refused(ros, tmp_path, args, text):
    proc, read_log = start(ros, tmp_path, *args)
    assert proc.wait(30) == 2
    assert text in read_log()
