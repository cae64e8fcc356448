"""The launch files under the real `ros2 launch` (ros2launch, launch, launch_ros of a full ROS 2
Jazzy install), stopped as a user stops them: Ctrl-C in the terminal, which sends SIGINT to the
launch and to every node of its process group. Pip installs have no ros2launch: these tests skip
there (../shared/tools/real-ros-tools.sh puts it in .venv). .ci/run installs it, and under CI=true
a missing ros2launch fails them."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from ddpg_ros_msgs.msg import Observation

from ddpg_ros.ddpg.checkpoint import load_policy
from ddpg_ros.signing import load_signing_key
from helpers.launching import alive, fleet_run
from helpers.recording_support import read_with_mcap
from helpers.ros_testing import BIN, Probe, make_checkpoint, new_domain, ros_env
from helpers.tools import tool_missing

try:
    import ros2launch  # noqa: F401
except ImportError:
    tool_missing("no ros2launch here (a full ROS 2 install has it; ../shared/tools/real-ros-tools.sh puts it in .venv)",
                 module=True)
pytestmark = pytest.mark.timeout(180)


def ros2_launch(tmp_path: Path, *arguments: str, domain: int | None = None) -> tuple[subprocess.Popen, Path]:
    """`ros2 launch ddpg_ros ARGUMENTS` in a session of its own (its process group is the terminal's),
    on `domain` (default: a new one)."""
    log = tmp_path / "launch.log"
    domain = new_domain() if domain is None else domain
    env = {**ros_env(domain), "AMENT_PREFIX_PATH": sys.prefix, "ROS_LOG_DIR": str(tmp_path / "ros_log")}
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


def error_lines(output: str) -> list[str]:
    return [line for line in output.splitlines() if "[ERROR]" in line or "[FATAL]" in line]


@pytest.mark.parametrize("launch_file, argument, line", [
    ("loop.launch.py", "rate_hz:=fast", "[ERROR] [launch.user]: launch argument rate_hz:=fast is not a number"),
    ("fleet.launch.py", "robots:=0", "[ERROR] [launch.user]: robots must be an integer >= 1, got '0'"),
    # Before: launch_ros's 'Parameter file path is not a file: nope.yaml' WARNING, and the nodes ran on defaults.
    ("loop.launch.py", "params_file:=nope.yaml",
     "[ERROR] [launch.user]: launch argument params_file 'nope.yaml': no such file or directory"),
    ("fleet.launch.py", "params_file:=nope.yaml",
     "[ERROR] [launch.user]: launch argument params_file 'nope.yaml': no such file or directory"),
    # Before: the robots ran, and nothing said that no bag would be made.
    ("fleet.launch.py", "trainer:=false bag:=f3/bag",
     "[ERROR] [launch.user]: bag:=f3/bag set the recorder or the trainer, and trainer:=false starts neither "
     "(they run on the learner's host): leave it out, or launch with trainer:=true")])
def test_a_launch_argument_that_cannot_be_used_is_one_line_and_exit_1(tmp_path, launch_file, argument, line):
    """Before: `[ERROR] [launch]: Caught exception in launch (see debug for traceback): ...`."""
    actor = make_checkpoint(tmp_path / "actor.safetensors", "Pendulum-v1")
    proc, log = ros2_launch(tmp_path, launch_file, f"checkpoint:={actor}", *argument.split())
    assert proc.wait(60) == 1
    output = log.read_text()
    assert error_lines(output) == [line] and "Traceback" not in output, output


def test_a_bad_node_parameter_is_the_nodes_one_line_and_the_launch_exits_1(tmp_path):
    """Before, three lines: the node's, `[ERROR] [sim_node-2]: process has died [pid ..., exit code
    2, cmd '...']` and `[ERROR] [launch]: Caught exception in launch (see debug for traceback):
    sim_node-2 exited with code 2; the launch is stopped`. The launch's log file keeps the second."""
    actor = make_checkpoint(tmp_path / "actor.safetensors", "Pendulum-v1")
    proc, log = ros2_launch(tmp_path, "loop.launch.py", f"checkpoint:={actor}", "mode:=bogus")
    assert proc.wait(90) == 1
    output = log.read_text()
    assert error_lines(output) == ["[sim_node-2] [FATAL] [sim_node]: mode must be one of realtime, lockstep, got 'bogus'"], output
    assert "process has died" in (tmp_path / "ros_log" / "latest" / "launch.log").read_text()


@pytest.mark.timeout(240)
def test_a_fleet_whose_sims_fail_says_why_once_a_sim_and_leaves_no_bag(tmp_path):
    """env_id:=nope.yaml: each sim's one line, the launch's exit 1, and no bag holding only
    metadata.yaml in the way of the corrected rerun (before: 'f3/bag exists and is not an empty
    directory; not overwriting')."""
    proc, log = ros2_launch(tmp_path, "fleet.launch.py", "env_id:=nope.yaml", "bag:=f3/bag")
    try:
        assert proc.wait(120) == 1
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    output = log.read_text()
    reason = f"[FATAL] [sim_node]: task '{tmp_path / 'nope.yaml'}': no such file or directory"
    assert sorted(error_lines(output)) == [f"[sim_node-{k}] {reason}" for k in (2, 4)], output
    assert "closed f3/bag: no message recorded, so no bag is left there" in output, output
    assert not (tmp_path / "f3" / "bag").exists()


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


def pid_of(executable: str, namespace: str) -> int:
    """The pid of the launch's `executable` node in `namespace` (launch_ros passes -r __ns:=NS)."""
    for entry in Path("/proc").iterdir():
        try:
            argv = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if any(a.endswith(executable.encode()) for a in argv[:2]) and f"__ns:={namespace}".encode() in argv:
            return int(entry.name)
    raise AssertionError(f"no {executable} in {namespace} is running")


@pytest.mark.timeout(300)
def test_the_fleet_launch_stops_a_killed_robots_partner_runs_the_other_on_and_its_trainer_learns(tmp_path):
    """robots:=2 with a params_file (robot1's episodes 50 steps, robot2's the env's 200): once
    /robot2's sim is SIGKILLed, its policy_node is stopped and /robot1 steps on; the trainer ends
    the launch after its updates, with its outputs and each loop's share of the data."""
    params = tmp_path / "params.yaml"
    params.write_text("/**:\n  ros__parameters:\n    action_timeout: 1.0\n"
                      "/robot1/sim_node:\n  ros__parameters:\n    max_episode_steps: 50\n")
    domain, proc = new_domain(), None
    probe = Probe(domain)
    try:
        seen = {robot: probe.record(Observation, f"/{robot}/observation") for robot in ("robot1", "robot2")}
        proc, log = ros2_launch(tmp_path, "fleet.launch.py", "robots:=2", "mode:=lockstep", f"params_file:={params}",
                                f"bag:={tmp_path / 'bag'}", f"trainer_out:={tmp_path / 'trainer'}", "updates:=600",
                                domain=domain)
        # The probe may find a loop some steps in: it waits for an episode end of robot1's and a
        # step past 50 of robot2's.
        probe.spin_until(lambda: any(m.truncated for _, m in seen["robot1"]) and
                         any(m.step > 50 for _, m in seen["robot2"]), 150,
                         f"both loops stepping:\n{log.read_text()[-3000:]}")
        robot1_ends = {m.step for _, m in seen["robot1"] if m.truncated}
        assert robot1_ends == {50} and max(m.step for _, m in seen["robot1"]) == 50  # the params_file's
        os.kill(pid_of("sim_node", "/robot2"), signal.SIGKILL)
        partner = pid_of("policy_node", "/robot2")
        probe.spin_until(lambda: not alive(partner), 30, f"/robot2's policy_node to stop:\n{log.read_text()[-3000:]}")
        stepped = len(seen["robot1"])
        probe.spin_until(lambda: len(seen["robot1"]) >= stepped + 100, 60, "/robot1 stepping on")
        proc.wait(240)  # the trainer's end stops the launch (its status is the trainer's: 0)
    finally:
        probe.close()
        if proc and proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    output = log.read_text()
    assert "stopping /robot2, the other robots go on" in output, output[-4000:]
    assert re.search(r"trainer: loop /robot1: [1-9]\d* transitions", output), output[-4000:]
    assert re.search(r"trainer: loop /robot2: [1-9]\d* transitions", output), output[-4000:]
    for name in ("actor.safetensors", "checkpoint.safetensors"):
        assert (tmp_path / "trainer" / name).is_file(), name
    assert load_policy(tmp_path / "trainer" / "actor.safetensors")[1].step == 600
    # Signed, as the pip launcher runs it: the learner's key pair made in the run folder first,
    # and every actor taken signed by it.
    key_id = load_signing_key(tmp_path / "fleet" / "keys" / "learner.key").key_id
    assert "made the key pair fleet/keys/learner.key and fleet/keys/learner.pub" in output
    assert re.search(rf"policy version \d+ from /ddpg_ros/actor \(env Pendulum-v1, signed by key {key_id}", output)
    assert "actor refused" not in output, output[-4000:]


def test_on_simulated_time_every_nodes_stamps_come_from_clock(tmp_path):
    """publish_clock:=true use_sim_time:=true record:=true: the observations are stamped with the
    sim's /clock, and every node's diagnostics and the recorder's log times are simulated time
    (0.05 s a Pendulum step from 0), not the wall clock's."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rosgraph_msgs.msg import Clock

    actor = make_checkpoint(tmp_path / "actor.safetensors", "Pendulum-v1")
    domain, proc = new_domain(), None
    probe = Probe(domain)
    try:
        clock = probe.record(Clock, "/clock")
        observations = probe.record(Observation, "observation")
        diagnostics = probe.record(DiagnosticArray, "/diagnostics")
        proc, log = ros2_launch(tmp_path, "loop.launch.py", f"checkpoint:={actor}", "mode:=lockstep",
                                "publish_clock:=true", "use_sim_time:=true", "record:=true",
                                f"bag:={tmp_path / 'bag'}", domain=domain)
        nodes = ("/sim_node", "/policy_node", "/recorder")
        probe.spin_until(lambda: len(observations) > 300 and {s.name.split(":")[0] for _, d in diagnostics
                                                              for s in d.status} >= set(nodes), 120,
                         f"the loop and every node's diagnostics:\n{log.read_text()[-3000:]}")
        output = ctrl_c(proc, log)
    finally:
        probe.close()
        if proc and proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0, output[-4000:]
    clocks = {stamp_ns(c.clock) for _, c in clock}
    stamps = [stamp_ns(m.header.stamp) for _, m in observations]
    # Each step advances simulated time by Pendulum's dt, 0.05 s; a reset does not. (The probe may
    # find the sim a few thousand lockstep steps after it started.)
    assert set(stamps) <= clocks and set(np.diff(stamps)) <= {0, 50_000_000}, stamps[:5]
    # The sim's time when it stopped: no stamp is later. The probe's last /clock is no bound: it may
    # still have held newer ones unread.
    latest = int(re.search(r"\[sim_node-\d+\] .*stopped after (\d+) steps", output)[1]) * 50_000_000
    assert max(stamps) <= latest
    for _, array in diagnostics:
        assert stamp_ns(array.header.stamp) <= latest, (array.status[0].name, array.header.stamp)
    recorded = read_with_mcap(tmp_path / "bag")
    log_times = [t for topic in ("/observation", "/action") for t, _ in recorded[topic]]
    assert len(log_times) > 300 and max(log_times) <= latest, (max(log_times), latest)


def stamp_ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


@pytest.mark.timeout(240)
@pytest.mark.parametrize("stop", ["ctrl-c", "a sim's end"])
def test_a_fleet_trainer_stopped_by_the_launch_saves_says_each_loops_share_and_finishes_cleanly(tmp_path, stop):
    """Before, the trainer exited 130, `[ERROR] [trainer-6]: process has died [... exit code 130
    ...]`, and when the launch's SIGINT came after the terminal's, in its final export, it printed
    only `trainer: interrupted`: no loop's share, no last export (1 of 2 Ctrl-Cs)."""
    arguments = ["fleet.launch.py", "robots:=1", "mode:=lockstep"]
    if stop == "a sim's end":  # the last robot's end stops the launch, and so the trainer
        params = tmp_path / "params.yaml"
        params.write_text("/**:\n  ros__parameters:\n    max_steps: 1500\n")
        arguments.append(f"params_file:={params}")
    proc, log = ros2_launch(tmp_path, *arguments)
    try:
        if stop == "ctrl-c":
            wait_for_text(proc, log, "/bag /robot1: env ", 120)  # trainer: reading fleet/RUN/bag /robot1: ...
            output = ctrl_c(proc, log)
        else:
            proc.wait(180)
            output = log.read_text()
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0, output[-4000:]
    assert "[ERROR]" not in output and "Traceback" not in output, output[-4000:]
    assert re.search(r"\[INFO\] \[trainer-\d+\]: process has finished cleanly", output), output[-4000:]
    assert re.search(r"trainer: loop /robot1: [1-9]\d* transitions", output), output[-4000:]
    assert "stopped (interrupted) after" in output, output[-4000:]
    assert load_policy(fleet_run(tmp_path / "fleet") / "trainer" / "actor.safetensors")[1].env_id == "Pendulum-v1"
