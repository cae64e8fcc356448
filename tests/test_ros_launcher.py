"""The pip launcher: starts the loop, forwards SIGINT, fails when a node dies."""

from __future__ import annotations

import os
import signal

import pytest

from helpers.launching import alive, start_launcher as start, wait_for, wait_for_children
from helpers.ros_testing import make_checkpoint

pytestmark = pytest.mark.timeout(120)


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
    pids = wait_for_children(read_log, 2)
    wait_for(read_log, "starting the loop")
    proc.send_signal(signal.SIGINT)
    assert proc.wait(30) == 0, read_log()
    assert not any(alive(p) for p in pids.values())
    assert "stopped after" in read_log()  # sim_node shut down through its own handler


def test_a_dying_node_stops_the_rest_and_fails_the_launch(ros, tmp_path, checkpoint):
    proc, read_log = start(ros, tmp_path, "--set", f"policy_node.checkpoint={checkpoint}")
    pids = wait_for_children(read_log, 2)
    wait_for(read_log, "loaded ")
    os.kill(pids["/policy_node"], signal.SIGKILL)
    code = proc.wait(30)
    assert code != 0, read_log()
    assert "policy_node exited with signal SIGKILL" in read_log()
    assert not alive(pids["/sim_node"])


@pytest.mark.parametrize("args, text", [
    (["--set", "nosuch.param=1"], "no node named 'nosuch'"),
    (["--set", "sim_node"], "NODE.PARAM=VALUE"),
])
def test_bad_overrides_are_refused(ros, tmp_path, args, text):
    proc, read_log = start(ros, tmp_path, *args)
    assert proc.wait(30) == 2
    assert text in read_log()
