import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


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
