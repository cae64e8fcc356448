"""SIGINT or SIGTERM while a node starts (policy_node spends seconds importing torch) is a quiet
stop: status 0, no traceback, one line at most before the node is up
(ddpg_ros.ros.node_start), through the pip launcher too when a sibling's fast failure stops it."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import time

import pytest

from helpers.ros_testing import BIN, ROOT, make_checkpoint, ros_env

pytestmark = pytest.mark.timeout(300)

STOPPED_WHILE_STARTING = "stopped while starting"
# Seconds after the node's imports began: 0 is inside every node's imports (numpy, rclpy, MuJoCo,
# torch); the later ones land further on, in the imports, rclpy.init or the node's construction.
DELAYS_S = (0.0, 0.5, 1.5)


def imports_begun(proc: subprocess.Popen, timeout: float = 60.0) -> None:
    """Wait until the program maps its first extension module from site-packages (numpy for the
    loop's nodes, rclpy for the recorder): the interpreter's own start (site, which a signal
    would interrupt too, before any program code runs) is over and the node's imports under way."""
    end = time.monotonic() + timeout
    while time.monotonic() < end and proc.poll() is None:
        with open(f"/proc/{proc.pid}/maps") as maps:
            if any("/site-packages/" in line for line in maps):
                return
        time.sleep(0.002)
    raise AssertionError(f"pid {proc.pid} imported nothing from site-packages (exit {proc.poll()})")


@pytest.fixture
def node_args(tmp_path) -> dict[str, list[str]]:
    checkpoint = make_checkpoint(tmp_path / "actor.safetensors", "Pendulum-v1")
    return {"sim_node": [], "policy_node": ["-p", f"checkpoint:={checkpoint}"], "recorder": []}


def start(ros, tmp_path, node: str, args: list[str], label: str) -> tuple[subprocess.Popen, object]:
    log = tmp_path / f"{node}.{label}.log"
    proc = ros.process([str(BIN / node), "--ros-args", *args], log, env=ros_env(ros.domain), cwd=tmp_path)
    return proc, log


def wait_for_first_line(proc: subprocess.Popen, log, timeout: float = 60.0) -> None:
    """Until the node's first log line: rclpy is up, the node being built."""
    end = time.monotonic() + timeout
    while "[INFO]" not in log.read_text():
        assert proc.poll() is None and time.monotonic() < end, log.read_text()
        time.sleep(0.01)


def assert_quiet_stop(proc: subprocess.Popen, log, what: str, while_starting: bool | None) -> None:
    """Exit 0, no traceback, and `while_starting`: True for a signal during the imports (node_start's
    one line, nothing else), False for one after the node's first line (node_main's StopSignal took
    the signals before it: never that line), None where either may be."""
    code = proc.wait(60)
    text = log.read_text()
    assert code == 0, f"{what}: exit {code}\n{text}"
    assert "Traceback" not in text and "KeyboardInterrupt" not in text, f"{what}:\n{text}"
    if while_starting is None:
        while_starting = STOPPED_WHILE_STARTING in text
    if while_starting:  # stopped before the node was up: that line only
        assert len(text.splitlines()) == 1 and STOPPED_WHILE_STARTING in text, f"{what}:\n{text}"
    else:
        assert STOPPED_WHILE_STARTING not in text, f"{what}:\n{text}"


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_during_start_up_is_a_quiet_exit_0(tmp_path, ros, node_args, sig):
    for delay in DELAYS_S:  # the three nodes side by side, each signalled `delay` s into its start
        runs = {node: start(ros, tmp_path, node, args, f"{sig.name}.{delay}") for node, args in node_args.items()}
        for node, (proc, _) in runs.items():
            imports_begun(proc)
            time.sleep(delay)
            proc.send_signal(sig)
        for node, (proc, log) in runs.items():
            # Right as its imports began, policy_node has 1 s of CPU time of them (torch) ahead
            # before StopSignal: the line must be there. The recorder's 0.1 s is too short to be sure
            # of beside two CPU hogs, and later signals may land before or after StopSignal.
            during_imports = True if delay == 0 and node == "policy_node" else None
            assert_quiet_stop(proc, log, f"{node}, {sig.name} after {delay} s", while_starting=during_imports)


def test_a_signal_once_the_node_logged_its_start_is_a_quiet_exit_0(tmp_path, ros, node_args):
    for node, args in node_args.items():
        proc, log = start(ros, tmp_path, node, args, "logged")
        wait_for_first_line(proc, log)
        proc.send_signal(signal.SIGINT)
        assert_quiet_stop(proc, log, f"{node}, SIGINT after its first line", while_starting=False)


def test_signals_repeated_until_the_node_is_gone_are_a_quiet_exit_0(tmp_path, ros, node_args):
    """A terminal's Ctrl-C reaches the whole group and `ros2 launch` sends its own SIGINT after it:
    one that came while Python finalized killed the node (exit -2: launch's '[ERROR] process has
    died'; `ros2 launch loop.launch.py managed:=true`, 2 of 6 Ctrl-Cs). A SIGINT every 3 ms from
    the node's start line to its end: -2 in 5 of 5 policy_node runs before the fix."""
    for node, args in node_args.items():
        proc, log = start(ros, tmp_path, node, args, "repeated")
        wait_for_first_line(proc, log)
        time.sleep(0.5)  # and running
        while proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            time.sleep(0.003)
        assert_quiet_stop(proc, log, f"{node}, SIGINT until it stopped", while_starting=False)


def test_launcher_stopping_a_starting_policy_node_shows_no_traceback(tmp_path, ros, node_args):
    """sim_node fails at once (mode:=fast), and the launcher stops policy_node, still importing
    torch: the launch says why it failed (sim_node's exit 2) and nothing about policy_node."""
    checkpoint = node_args["policy_node"][1].split(":=", 1)[1]
    launched = subprocess.run([str(BIN / "launcher"), str(ROOT / "launch" / "loop.yaml"),
                               "--set", f"policy_node.checkpoint={checkpoint}", "--set", "sim_node.mode=fast"],
                              env=ros_env(ros.domain), cwd=tmp_path, capture_output=True, text=True, timeout=120)
    output = launched.stdout + launched.stderr
    assert launched.returncode == 2, output
    assert "sim_node exited with exit code 2" in output and "mode must be one of" in output, output
    assert "Traceback" not in output and "KeyboardInterrupt" not in output, output
    assert not re.search(r"\[launcher\] policy_node: ", output), output  # it stopped with status 0


def test_a_ctrl_c_while_the_trainer_starts_is_one_line_and_exit_130(tmp_path, ros):
    """`trainer` imports torch and its commands for seconds: a Ctrl-C then is one line and 130,
    the status of a Ctrl-C later in a run (before: a KeyboardInterrupt traceback)."""
    for delay in DELAYS_S:
        log = tmp_path / f"trainer.{delay}.log"
        proc = ros.process([str(BIN / "trainer"), "gym", "--env", "Pendulum-v1", "--steps", "100000", "--out",
                            str(tmp_path / f"run{delay}"), "--no-progress"], log, cwd=tmp_path)
        imports_begun(proc)
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(60) == 130, log.read_text()
        text = log.read_text()
        assert "Traceback" not in text and "KeyboardInterrupt" not in text, f"after {delay} s:\n{text}"


def test_a_trainer_stopped_while_starting_exits_with_its_stop_status(tmp_path, ros):
    """--stop-status 0, as the fleet launch passes it: a stop while torch imports is the same clean
    stop as one later in the run (before, 130 there gave launch's `process has died` ERROR)."""
    log = tmp_path / "trainer.log"
    proc = ros.process([str(BIN / "trainer"), "bags", "--watch", str(tmp_path / "bag"), "--env", "Pendulum-v1",
                        "--out", str(tmp_path / "run"), "--stop-status", "0"], log, cwd=tmp_path)
    imports_begun(proc)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(60) == 0, log.read_text()
    assert "Traceback" not in log.read_text(), log.read_text()


# trainer's main with building the options slowed down: the window between its start-up handler
# and a command's own Ctrl-C handling, a few milliseconds otherwise, made seconds long.
SLOW_OPTIONS = """
import sys, time
import trainer.cli as cli
build_parser = cli.build_parser
def slow_build_parser():
    print("building the options", flush=True)
    time.sleep(30)
    return build_parser()
cli.build_parser = slow_build_parser
sys.argv = ["trainer", "gym", "--help"]
import trainer.__main__
sys.exit(trainer.__main__.main())
"""


def test_a_ctrl_c_while_the_trainer_builds_its_options_is_one_line_and_exit_130(tmp_path, ros):
    """Before the fix, a Ctrl-C there was a KeyboardInterrupt traceback (in the full suite, the
    1.5 s delay of the test above landed in it once)."""
    log = tmp_path / "trainer.log"
    proc = ros.process([sys.executable, "-c", SLOW_OPTIONS], log, cwd=ROOT)
    end = time.monotonic() + 60
    while "building the options" not in log.read_text():
        assert proc.poll() is None and time.monotonic() < end, log.read_text()
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(60) == 130, log.read_text()
    text = log.read_text()
    assert "Traceback" not in text and "KeyboardInterrupt" not in text and "trainer: interrupted" in text, text
