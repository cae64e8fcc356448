"""Running a launch description's nodes: start each, watch them, stop them all together.

SIGINT/SIGTERM reach the launcher only (each child runs in its own session) and are
forwarded once; when one node exits, the others are stopped, but for a robot's node in a fleet,
which stops that robot's nodes only while another robot runs; the exit status says whether a
node died (a non-zero exit code or a signal).
"""

from __future__ import annotations

import signal
import subprocess
import tempfile
import time
from pathlib import Path

from ddpg_ros.processes import carry_nice_into_session, stop_processes
from ddpg_ros.ros.launch_description import NodeSpec, command

# What a process stopped by the launcher's SIGINT may exit with besides 0: 128 + SIGINT, the
# shell's code for a Ctrl-C, which `trainer` returns when interrupted.
INTERRUPTED = 128 + signal.SIGINT


def describe_exit(code: int) -> str:
    return f"signal {signal.Signals(-code).name}" if code < 0 else f"exit code {code}"


class Supervisor:
    def __init__(self, specs: list[NodeSpec], grace_s: float = 10.0, log=print):
        self.specs = specs
        self.grace_s = grace_s
        self.log = log
        self.children: list[tuple[NodeSpec, subprocess.Popen]] = []
        self.stop_signal: int | None = None
        self.stopped: set[int] = set()  # the pids the launcher asked to stop
        self.first_failure: int | None = None  # the exit code of the first process that died by itself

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
                    proc = subprocess.Popen(cmd, start_new_session=True, preexec_fn=carry_nice_into_session)
                    self.log(f"[launcher] started {spec.label} (pid {proc.pid})")
                    self.children.append((spec, proc))
                return self._supervise()
        finally:
            self._stop(self.children)
            for s, handler in old.items():
                signal.signal(s, handler)

    def _running(self) -> list[tuple[NodeSpec, subprocess.Popen]]:
        return [(spec, proc) for spec, proc in self.children if proc.poll() is None]

    def _next_exit(self, watched: set[int]) -> tuple[NodeSpec, subprocess.Popen] | None:
        """Wait until a node of `watched` (pids) exits or a stop signal arrives (None)."""
        while self.stop_signal is None:
            for spec, proc in self.children:
                if proc.pid in watched and proc.poll() is not None:
                    return spec, proc
            time.sleep(0.05)
        return None

    def _supervise(self) -> int:
        watched = {proc.pid for _, proc in self.children}
        while (exited := self._next_exit(watched)) is not None:
            spec, proc = exited
            code = proc.returncode
            watched.discard(proc.pid)
            if code != 0 and self.first_failure is None:
                self.first_failure = code
            robot = [(s, p) for s, p in self._running() if spec.group and s.group == spec.group]
            if spec.group and any(s.group and s.group != spec.group for s, _ in self._running()):
                self.log(f"[launcher] {spec.label} exited with {describe_exit(code)}; stopping {spec.group}, "
                         f"the other robots go on")
                self._stop(robot)
                watched -= {p.pid for _, p in robot}
                continue
            self.log(f"[launcher] {spec.label} exited with {describe_exit(code)}; stopping the others")
            break
        else:
            self.log(f"[launcher] {signal.Signals(self.stop_signal).name}: stopping all nodes")
        return self._exit_status()

    def _exit_status(self) -> int:
        codes = self._stop(self.children)
        failed = [(spec.label, c) for (spec, proc), c in zip(self.children, codes)
                  if c != 0 and not (c == INTERRUPTED and proc.pid in self.stopped)]
        for label, c in failed:
            self.log(f"[launcher] {label}: {describe_exit(c)}")
        if self.first_failure is not None:
            return self.first_failure if self.first_failure > 0 else 128 - self.first_failure
        return 1 if failed else 0

    def _stop(self, children: list[tuple[NodeSpec, subprocess.Popen]]) -> list[int]:
        self.stopped |= {proc.pid for _, proc in children if proc.poll() is None}
        return stop_processes([p for _, p in children], signal.SIGINT, self.grace_s)
