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
