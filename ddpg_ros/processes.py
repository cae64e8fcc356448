"""Stopping child processes politely, then firmly (no rclpy, no torch); `Children`, a group of
them that log to files.

The launcher, the latency tool, the demo and `trainer robustness --live` own child processes. Each child gets
`first_signal` (SIGINT: a node drains its queues and closes its bag) and `grace_s` to
exit, then SIGTERM, then SIGKILL, so nothing outlives the program that started it.
Each child runs in a session of its own, and `carry_nice_into_session` keeps its nice value
meaningful there.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path
from typing import Callable


def carry_nice_into_session() -> None:
    """A child's `preexec_fn` after it has made a session of its own: give the session's
    autogroup the nice value the process inherited. Where the kernel groups by session
    (autogroup, on by default), it shares the CPU between sessions before nice applies, so the
    demo's loops at nice 10, each node in its own session, still left the trainer 0.25 of 2
    cores against 4 lockstep Pendulum loops (benchmarks/fleet.py, 11 updates/s)."""
    nice = os.nice(0)
    if nice <= 0:
        return
    try:
        Path("/proc/self/autogroup").write_text(str(nice))
    except OSError:  # no autogroup (disabled, or not Linux): nice alone is what applies
        pass


def stop_processes(procs: list[subprocess.Popen], first_signal: int = signal.SIGINT, grace_s: float = 10.0,
                   escalation_s: float = 3.0, log: Callable[[str], None] | None = None) -> list[int]:
    """Ask each running process to stop (`first_signal`), then SIGTERM, then SIGKILL, each
    after the previous one's wait; their exit codes. `log` hears each escalation."""
    for sig, wait_s in ((first_signal, grace_s), (signal.SIGTERM, escalation_s), (signal.SIGKILL, escalation_s)):
        running = [p for p in procs if p.poll() is None]
        if not running:
            break
        if sig != first_signal and log is not None:
            log(f"{len(running)} process(es) did not stop; sending {signal.Signals(sig).name}")
        for p in running:
            try:
                p.send_signal(sig)
            except ProcessLookupError:
                pass
        end = time.monotonic() + wait_s
        while time.monotonic() < end and any(p.poll() is None for p in running):
            time.sleep(0.05)
    return [p.wait() for p in procs]


class Children:
    """Child processes of one run (a measurement, a robustness cell), each in its own session,
    logging to `logs`/NAME.log."""

    def __init__(self, env: dict, logs: Path):
        self.env = env
        self.logs = logs
        self.procs: list[tuple[str, subprocess.Popen, object]] = []

    def start(self, name: str, cmd: list[str]) -> subprocess.Popen:
        log = open(self.logs / f"{name}.log", "w")
        proc = subprocess.Popen(cmd, env=self.env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        self.procs.append((name, proc, log))
        return proc

    def log_tail(self, name: str, n: int = 2000) -> str:
        path = self.logs / f"{name}.log"
        return path.read_text()[-n:] if path.exists() else ""

    def stop(self, grace_s: float = 10.0) -> dict[str, int]:
        codes = dict(zip((name for name, _, _ in self.procs),
                         stop_processes([p for _, p, _ in self.procs], signal.SIGINT, grace_s)))
        for _, _, log in self.procs:
            log.close()
        return codes
