"""The pip launcher in tests: start it on a test's domain, read which children it started,
wait for a line of its log; the run folder a fleet launch made; and whether a pid still runs, for
every test that stops processes."""

from __future__ import annotations

import os
import re
import sys
import time
from pathlib import Path

from helpers.ros_testing import ROOT, ros_env

LAUNCHER = os.path.join(os.path.dirname(sys.executable), "launcher")


def start_launcher(ros, tmp_path: Path, *args: str, description: str = "loop.yaml"):
    """The launcher on launch/`description` in `tmp_path`, on the test's domain; it and a reader
    of its log. `ros` stops it at the test's end (SIGINT: it stops its nodes), also when the test
    failed, so a fleet left running cannot take the CPU of the modules after it."""
    proc = ros.process([LAUNCHER, str(ROOT / "launch" / description), *args], tmp_path / "launcher.log",
                       env=ros_env(ros.domain), cwd=tmp_path)
    return proc, lambda: (tmp_path / "launcher.log").read_text()


def launched_pids(log: str) -> dict[str, int]:
    """The children a launcher's log says it started, by label (/robot1/sim_node, trainer, ...)."""
    return {label: int(pid) for label, pid in re.findall(r"started (\S+) \(pid (\d+)\)", log)}


def wait_for_children(read_log, count: int, timeout: float = 30) -> dict[str, int]:
    """launched_pids once the log names `count` children."""
    end = time.monotonic() + timeout
    while len(found := launched_pids(read_log())) < count:
        assert time.monotonic() < end, f"fewer than {count} children started in {timeout} s:\n{read_log()}"
        time.sleep(0.1)
    return found


def wait_for(read_log, text: str, timeout: float = 60) -> None:
    end = time.monotonic() + timeout
    while text not in read_log():
        assert time.monotonic() < end, f"{text!r} not in\n{read_log()}"
        time.sleep(0.2)


def fleet_run(fleet: Path, timeout: float = 60) -> Path:
    """The run folder a fleet launch writes in `fleet` (launch/fleet.yaml's fleet/$(run)/: the bag
    and the trainer's run; beside it the keys and each robot's actor state, kept across runs), once
    it is there; a test launches one fleet."""
    end = time.monotonic() + timeout
    while not (runs := [p for p in fleet.glob("2*") if p.is_dir()]):
        assert time.monotonic() < end, f"no run folder in {fleet} in {timeout} s"
        time.sleep(0.1)
    assert len(runs) == 1, runs
    return runs[0]


def alive(pid: int) -> bool:
    """Whether `pid` runs; a zombie is dead for our purpose (its parent reaps it later)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except FileNotFoundError:
        return False
