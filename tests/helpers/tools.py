"""What a test does when a tool it needs is missing here (ros2launch, network namespaces, setpriv)."""

from __future__ import annotations

import os
from typing import NoReturn

import pytest


def tool_missing(reason: str, module: bool = False) -> NoReturn:
    """Skip, where a user's pip install lacks the tool; fail under CI (CI=true), whose .ci/run
    installs every tool the suite needs, so that a lost install step shows as a failure and not
    as a skipped test. `module`: called at a test module's top level."""
    if os.environ.get("CI") == "true":
        pytest.fail(f"{reason}; CI=true, where .ci/run installs it", pytrace=False)
    pytest.skip(reason, allow_module_level=module)
