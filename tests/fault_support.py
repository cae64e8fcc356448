"""Helpers for the fault and latency-tool tests: their own ROS domains, 70..85
(tests/ros_testing.py's loop tests take 1..69, tests/recording_support.py's 86..101),
each test its own, with localhost-only discovery (ros_testing.ros_env)."""

from __future__ import annotations

import itertools
import os

_domains = itertools.count(os.getpid() % 16)


def new_domain() -> int:
    return 70 + next(_domains) % 16
