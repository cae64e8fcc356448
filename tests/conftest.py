import os
import signal
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# As trainer does (trainer/__init__.py), for the torch of this process and of every program the
# tests start: OpenMP threads that sleep while they wait, not spin, on a machine other work shares.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def run_trainer_process(*args: str, cwd: Path | None = None, timeout: float = 600):
    """`trainer ...` in a real subprocess, as a user types it, on a ROS domain of its own (for
    --live and --publish-actor): for a test of the entry point, of a signal, or of a run that
    another process watches."""
    import subprocess

    from helpers.ros_testing import new_domain

    return subprocess.run(
        [sys.executable, "-m", "trainer.cli", *args], cwd=cwd or ROOT, capture_output=True, text=True,
        timeout=timeout, env={**os.environ, "PYTHONPATH": str(ROOT), "ROS_DOMAIN_ID": str(new_domain())},
    )


def run_trainer(*args: str, cwd: Path | None = None, timeout: float = 600):
    """`trainer ...` through trainer.cli.main in this process, its output captured: what the
    subprocess gives (exit status, stdout, stderr) without 2-4 s of imports per call (about 170
    calls in the suite). `timeout` is the subprocess's; here pytest-timeout guards the test."""
    import contextlib
    import io
    import subprocess
    from unittest import mock

    import torch

    from helpers.ros_testing import new_domain
    from trainer.cli import main

    stdout, stderr = io.StringIO(), io.StringIO()
    threads = torch.get_num_threads()  # --threads sets this process's
    try:
        with mock.patch.dict(os.environ, {"ROS_DOMAIN_ID": str(new_domain())}), contextlib.chdir(cwd or ROOT), \
                contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
            try:
                code = main(list(args))
            except SystemExit as exit_:  # argparse's exit, trainer's parser.exit(2, ...)
                code = exit_.code if isinstance(exit_.code, int) else 1
    finally:
        torch.set_num_threads(threads)
    return subprocess.CompletedProcess(["trainer", *args], code, stdout.getvalue(), stderr.getvalue())


@pytest.fixture
def trainer():
    return run_trainer


@pytest.fixture
def trainer_process():
    return run_trainer_process


@pytest.fixture
def ros(tmp_path, request):
    """Node processes and probes for one test (helpers.ros_testing.RosProcesses), all stopped
    at its end, with their logs shown when it failed."""
    from helpers.ros_testing import RosProcesses

    processes = RosProcesses(tmp_path)
    yield processes
    call = getattr(request.node, "report_call", None)
    processes.close(show_logs=call is not None and call.failed)


# The tiers, decided here and nowhere else: `make test-quick` runs `-m "not slow and not ros"`,
# `make test` and CI everything.
# ros: the test starts node processes. A test taking the `ros` fixture does; these start them
# otherwise (a launch, the demo, the latency tool, `trainer robustness --live`, a node's exit).
STARTS_NODES = (
    "tests/test_fleet_hosts.py::",
    "tests/test_latency_tool.py::test_short_run",
    "tests/test_latency_tool.py::test_budget_exceeded",
    "tests/test_latency_tool.py::test_the_ros2_control_loop",
    "tests/test_latency_tool.py::test_a_task_file_is_measured",
    "tests/test_latency_tool.py::test_a_refused_rt_priority",
    "tests/test_robust_training.py::test_policy_node_composes_the_last_action_as_training_did",
    "tests/test_robustness.py::test_live_cells",
    "tests/test_robustness_scales.py::test_live_cells",
    "tests/test_ros2_launch.py::",
    "tests/test_ros_parameters.py::",
    "tests/test_task_robot_logs.py::test_the_robot_log",
    "tests/test_task_robot_logs.py::test_trainer_bags_trains_on_the_robot_log",
    "tests/test_task_robot_logs.py::test_the_composed_rewards",
    "tests/test_task_robot_logs.py::test_each_fall",
    "tests/test_trainer_bags_demo.py::",
)
# slow: a learning run, one that trains until the actor has learned something.
LEARNING_RUNS = (
    "tests/test_fleet_launcher.py::test_the_fleet_learns",
    "tests/test_robot_logs.py::test_td3_bc_learns",
    "tests/test_trainer_bags.py::test_learns_from_a_bag",
    "tests/test_trainer_bags_demo.py::test_demo_learns",
    "tests/test_trainer_gym.py::test_pendulum_is_learned",
)


def pytest_collection_modifyitems(items):
    for item in items:
        if "ros" in item.fixturenames or item.nodeid.startswith(STARTS_NODES):
            item.add_marker(pytest.mark.ros)
        if item.nodeid.startswith(LEARNING_RUNS):
            item.add_marker(pytest.mark.slow)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """Each phase's report on the test item (item.report_call), for a fixture to see whether
    the test failed."""
    outcome = yield
    report = outcome.get_result()
    setattr(item, f"report_{report.when}", report)


# Every process a test module starts carries this variable (children inherit the environment,
# and ros_env copies it), so that one still running after the module ends is found even when
# its parent died and it was re-parented. Programs left running by one module share a later
# module's ROS domain (101 domains for ~460 tests) and its CPU: tests of later modules then
# fail on states "the sim never had", in twice their usual time.
_MODULE_MARK = "DDPG_ROS_TEST_MODULE"


def _processes_marked(mark: str) -> dict[int, str]:
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            if f"{_MODULE_MARK}={mark}".encode() in (entry / "environ").read_bytes().split(b"\0"):
                found[int(entry.name)] = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()[:300]
        except OSError:  # gone, or not ours to read
            continue
    return found


@pytest.fixture(scope="module", autouse=True)
def no_process_outlives_its_module(request):
    """Fails the module's last test when a process it started still runs 10 s after the
    module's fixtures stopped theirs, and kills it so that it cannot harm the modules after."""
    mark = f"{os.getpid()}:{request.module.__name__}"
    os.environ[_MODULE_MARK] = mark
    yield
    del os.environ[_MODULE_MARK]
    deadline = time.monotonic() + 10  # a node given SIGINT at teardown may still be closing its bag
    while (left := _processes_marked(mark)) and time.monotonic() < deadline:
        time.sleep(0.2)
    for pid in left:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    assert not left, f"{request.module.__name__} left processes running (killed now): {left}"
