"""The loop's nodes as child processes, for the benchmarks that run it (no launcher needed)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

from ddpg_ros.ros.launch_description import parameter_arguments

BIN = Path(sys.executable).parent


def ros_env(domain: int) -> dict:
    """This host only, a domain of the run's own."""
    return {**os.environ, "ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}


def start_node(exe: str, params: dict, env: dict, log: Path) -> subprocess.Popen:
    cmd = [str(BIN / exe), "--ros-args", *parameter_arguments(params)]
    return subprocess.Popen(cmd, env=env, stdout=open(log, "w"), stderr=subprocess.STDOUT)


def run_until_sim_exits(sim: subprocess.Popen, others: list[subprocess.Popen], timeout_s: float, log: Path) -> None:
    """Wait for sim_node's max_steps, then stop the others with SIGINT (the recorder closes its bag)."""
    try:
        if sim.wait(timeout_s) != 0:
            raise SystemExit(f"sim_node failed:\n{log.read_text()[-2000:]}")
    finally:
        for proc in others:
            proc.send_signal(signal.SIGINT)
        for proc in others:
            proc.wait(30)
