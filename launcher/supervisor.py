"""Running a launch description's nodes: start each, watch them, stop them all together.

SIGINT/SIGTERM reach the launcher only (each child runs in its own session) and are
forwarded once; when one node exits, the others are stopped; the exit status says whether
a node died (a non-zero exit code or a signal).
"""

from __future__ import annotations

import signal
import subprocess
import tempfile
import time
from pathlib import Path

from ddpg_ros.processes import stop_processes
from ddpg_ros.ros.launch_description import NodeSpec, command


def describe_exit(code: int) -> str:
    return f"signal {signal.Signals(-code).name}" if code < 0 else f"exit code {code}"


class Supervisor:
    def __init__(self, specs: list[NodeSpec], grace_s: float = 10.0, log=print):
        self.specs = specs
        self.grace_s = grace_s
        self.log = log
        self.children: list[tuple[NodeSpec, subprocess.Popen]] = []
        self.stop_signal: int | None = None

    def _on_signal(self, signum, frame) -> None:
        self.stop_signal = signum

    def run(self) -> int:
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            with tempfile.TemporaryDirectory(prefix="ddpg_ros_launch_") as tmp:
                for spec in self.specs:
                    cmd = command(spec, Path(tmp))
                    # Own session: a Ctrl-C in the terminal reaches the launcher only, which
                    # forwards it once, instead of every child getting it at the same time.
                    proc = subprocess.Popen(cmd, start_new_session=True)
                    self.log(f"[launcher] started {spec.namespace or ''}/{spec.name} (pid {proc.pid})")
                    self.children.append((spec, proc))
                return self._supervise()
        finally:
            self._stop_all()
            for s, handler in old.items():
                signal.signal(s, handler)

    def _first_exit(self) -> tuple[NodeSpec, int] | None:
        """Wait until a node exits (its spec and code) or a stop signal arrives (None)."""
        while self.stop_signal is None:
            for spec, proc in self.children:
                code = proc.poll()
                if code is not None:
                    return spec, code
            time.sleep(0.05)
        return None

    def _supervise(self) -> int:
        first_exit = self._first_exit()
        if first_exit is not None:
            spec, code = first_exit
            self.log(f"[launcher] {spec.name} exited with {describe_exit(code)}; stopping the others")
        else:
            self.log(f"[launcher] {signal.Signals(self.stop_signal).name}: stopping all nodes")
        codes = self._stop_all()
        failed = [(spec.name, c) for (spec, _), c in zip(self.children, codes) if c != 0]
        for name, c in failed:
            self.log(f"[launcher] {name}: {describe_exit(c)}")
        if first_exit is not None and first_exit[1] != 0:
            return first_exit[1] if first_exit[1] > 0 else 128 - first_exit[1]
        return 1 if failed else 0

    def _stop_all(self) -> list[int]:
        return stop_processes([p for _, p in self.children], signal.SIGINT, self.grace_s)
