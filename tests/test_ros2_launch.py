"""The launch files under the real `ros2 launch` (ros2launch, launch, launch_ros of a full ROS 2
Jazzy install), stopped as a user stops them: Ctrl-C in the terminal, which sends SIGINT to the
launch and to every node of its process group. Pip installs and CI have no ros2launch: these
tests skip there (put it in .venv with ../shared/tools/real-ros-tools.sh to run them)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from helpers.ros_testing import BIN, ROOT, make_checkpoint, new_domain, ros_env

pytest.importorskip("ros2launch", reason="no ros2launch here (a full ROS 2 install has it)")
pytestmark = pytest.mark.timeout(180)


def ros2_launch(tmp_path: Path, *arguments: str) -> tuple[subprocess.Popen, Path]:
    """`ros2 launch ddpg_ros ARGUMENTS` in a session of its own (its process group is the terminal's)."""
    log = tmp_path / "launch.log"
    env = {**ros_env(new_domain()), "AMENT_PREFIX_PATH": sys.prefix, "ROS_LOG_DIR": str(tmp_path / "ros_log")}
    with log.open("w") as out:
        proc = subprocess.Popen([str(BIN / "ros2"), "launch", "ddpg_ros", *arguments], cwd=tmp_path, env=env,
                                stdout=out, stderr=subprocess.STDOUT, start_new_session=True,
                                preexec_fn=_ctrl_c_as_in_a_terminal)
    return proc, log


def _ctrl_c_as_in_a_terminal() -> None:
    """SIGINT's default action in the child: a test run as a shell's background job inherits
    SIGINT ignored, and Python (ros2 launch) then keeps ignoring it."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def wait_for_text(proc: subprocess.Popen, log: Path, text: str, timeout: float) -> None:
    end = time.monotonic() + timeout
    while text not in log.read_text():
        if proc.poll() is not None or time.monotonic() > end:
            os.killpg(proc.pid, signal.SIGKILL)  # the launch and its nodes
            raise AssertionError(f"no {text!r} in the launch output:\n{log.read_text()[-4000:]}")
        time.sleep(0.2)


def ctrl_c(proc: subprocess.Popen, log: Path) -> str:
    """What the terminal's Ctrl-C does: SIGINT to the whole process group; the launch's output."""
    os.killpg(proc.pid, signal.SIGINT)
    try:
        proc.wait(60)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        raise AssertionError(f"the launch did not stop in 60 s:\n{log.read_text()[-4000:]}")
    return log.read_text()


@pytest.mark.parametrize("managed", ["false", "true"])
def test_ctrl_c_stops_the_loop_launch_with_status_0_and_no_error(tmp_path, managed):
    """Before the fix, managed:=true ended with exit 1 and, twice, `[ERROR] [launch]: Caught
    exception in launch ...: Cannot shutdown a ROS adapter that is not running`: every node that
    exited during the shutdown asked for another Shutdown."""
    actor = make_checkpoint(tmp_path / "actor.safetensors", "Pendulum-v1")
    proc, log = ros2_launch(tmp_path, "loop.launch.py", f"checkpoint:={actor}", "env_id:=Pendulum-v1",
                            "rate_hz:=20", f"managed:={managed}")
    wait_for_text(proc, log, "starting the loop", 90)  # the sim found policy_node answering: active, if managed
    output = ctrl_c(proc, log)
    assert proc.returncode == 0, output[-4000:]
    assert "[ERROR]" not in output and "Traceback" not in output, output[-4000:]
    assert "stopped after" in output  # sim_node's own stop line: it stopped, not killed


def test_a_launch_argument_that_is_not_a_number_is_named(tmp_path):
    actor = make_checkpoint(tmp_path / "actor.safetensors", "Pendulum-v1")
    proc, log = ros2_launch(tmp_path, "loop.launch.py", f"checkpoint:={actor}", "rate_hz:=fast")
    assert proc.wait(60) != 0
    output = log.read_text()
    assert "launch argument rate_hz:=fast is not a number" in output and "Traceback" not in output, output


def test_use_sim_time_without_a_clock_is_said_by_the_nodes(tmp_path):
    """use_sim_time:=true reaches every node; without publish_clock:=true nothing publishes /clock,
    and the nodes say so, where before the observations were stamped 0 silently."""
    actor = make_checkpoint(tmp_path / "actor.safetensors", "Pendulum-v1")
    proc, log = ros2_launch(tmp_path, "loop.launch.py", f"checkpoint:={actor}", "use_sim_time:=true")
    warning = "use_sim_time is true and nothing publishes /clock"
    end = time.monotonic() + 90
    while not all(f"[{node}]: {warning}" in log.read_text() for node in ("sim_node", "policy_node")):
        assert proc.poll() is None and time.monotonic() < end, log.read_text()[-4000:]
        time.sleep(0.2)
    output = ctrl_c(proc, log)
    assert proc.returncode == 0, output[-4000:]
