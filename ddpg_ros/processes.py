"""Stopping child processes politely, then firmly (no rclpy, no torch).

The launcher, the latency tool and the demo all own child processes. Each child gets
`first_signal` (SIGINT: a node drains its queues and closes its bag) and `grace_s` to
exit, then SIGTERM, then SIGKILL, so nothing outlives the program that started it.
"""

from __future__ import annotations

import signal
import subprocess
import time
from typing import Callable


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
