"""CPU time of a process tree, by role, from /proc (Linux; no psutil in the venv).

A thread samples every process below a root pid once a second and keeps each one's latest
utime + stime, so a process that exits between samples keeps what it used up to its last
sample (at most a second of it is missed). The machine's busy share over the same time comes
from /proc/stat: what the tree used beside what everything on the machine used.
"""

from __future__ import annotations

import os
import threading
import time
from collections import Counter
from pathlib import Path

TICKS_PER_S = os.sysconf("SC_CLK_TCK")
ROLES = ("sim_node", "policy_node", "recorder", "launcher")


def _stat_fields(pid: int) -> list[str] | None:
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return text[text.rindex(")") + 2:].split()  # after "pid (comm) ": state is field 0


def _children_of() -> dict[int, list[int]]:
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit() and (fields := _stat_fields(int(entry))) is not None:
            children.setdefault(int(fields[1]), []).append(int(entry))
    return children


def _descendants(root: int) -> list[int]:
    children, found, todo = _children_of(), [], [root]
    while todo:
        pid = todo.pop()
        found.append(pid)
        todo += children.get(pid, [])
    return found


def role_of(pid: int) -> str:
    """What a process of the fleet is, from its command line."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return "gone"
    if "trainer.cli" in argv:
        return "trainer"
    for arg in argv[:3]:
        name = Path(arg).name
        if name in ROLES or arg == "launcher":
            return "launcher" if arg == "launcher" else name
    return "demo" if "demo" in argv else "other"


def machine_ticks() -> tuple[int, int]:
    """(busy, total) jiffies of every CPU since boot."""
    values = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    idle = values[3] + values[4]  # idle + iowait
    return sum(values) - idle, sum(values)


class TreeCpu:
    """CPU seconds per role of the processes under `root`, sampled in a thread until stop()."""

    def __init__(self, root: int, period_s: float = 1.0):
        self.root, self.period_s = root, period_s
        self.ticks: dict[int, int] = {}
        self.roles: dict[int, str] = {}
        self.start_s, self.start_machine = time.monotonic(), machine_ticks()
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _sample(self) -> None:
        for pid in _descendants(self.root):
            fields = _stat_fields(pid)
            if fields is None:
                continue
            if pid not in self.roles:
                self.roles[pid] = role_of(pid)
            self.ticks[pid] = int(fields[11]) + int(fields[12])  # utime, stime

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            self._sample()

    def stop(self) -> dict:
        """{role: cores used on average (CPU seconds / wall seconds)}, the process count per role,
        the machine's busy cores over the same time (everything on it, this tree included) and
        what of them was outside the tree (other jobs, and this script)."""
        self._stop.set()
        self.thread.join(5)
        wall = time.monotonic() - self.start_s
        busy0, total0 = self.start_machine
        busy1, total1 = machine_ticks()
        seconds: Counter = Counter()
        for pid, ticks in self.ticks.items():
            seconds[self.roles[pid]] += ticks / TICKS_PER_S
        cores = {role: round(s / wall, 3) for role, s in sorted(seconds.items())}
        machine = (busy1 - busy0) / max(total1 - total0, 1) * os.cpu_count()
        return {"cores": cores, "processes": dict(Counter(self.roles.values())), "wall_s": round(wall, 1),
                "machine_busy_cores": round(machine, 3),
                "outside_tree_cores": round(max(machine - sum(seconds.values()) / wall, 0.0), 3)}
