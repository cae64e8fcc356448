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


def run_trainer(*args: str, cwd: Path | None = None, timeout: float = 600):
    """`trainer ...` in a real subprocess, as a user types it."""
    import subprocess

    return subprocess.run(
        [sys.executable, "-m", "trainer.cli", *args], cwd=cwd or ROOT, capture_output=True, text=True,
        timeout=timeout, env={**os.environ, "PYTHONPATH": str(ROOT)},
    )


@pytest.fixture
def trainer():
    return run_trainer


@pytest.fixture
def ros(tmp_path, request):
    """Node processes and probes for one test (helpers.ros_testing.RosProcesses), all stopped
    at its end, with their logs shown when it failed."""
    from helpers.ros_testing import RosProcesses

    processes = RosProcesses(tmp_path)
    yield processes
    call = getattr(request.node, "report_call", None)
    processes.close(show_logs=call is not None and call.failed)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """Each phase's report on the test item (item.report_call), for a fixture to see whether
    the test failed."""
    outcome = yield
    report = outcome.get_result()
    setattr(item, f"report_{report.when}", report)


# Every process a test module starts carries this variable (children inherit the environment,
# and ros_env copies it), so that one still running after the module ends is found even when
# its parent died and it was re-parented. In CI run 28, programs left running by one module
# shared a later module's ROS domain (101 domains for ~460 tests) and its CPU: eight tests of
# later modules failed on states "the sim never had" and twice their usual time.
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
