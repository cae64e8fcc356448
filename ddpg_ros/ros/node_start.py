"""The first code a node executable runs (its console script and `python -m`): a stop while it
starts is a quiet exit 0 (no torch, no rclpy: it runs before them).

policy_node spends about 2 s importing torch, sim_node about 1 s importing MuJoCo and rclpy,
before node_main's StopSignal takes SIGINT and SIGTERM. Python's own SIGINT handler raises
KeyboardInterrupt wherever the import is (a traceback, exit -2: 254 through `ros2 run`), and
SIGTERM kills (-15); `ros2 launch` and the launcher send SIGINT to a starting node when a
sibling fails fast. Until StopSignal replaces it, the handler here ends the process at once with
one line and status 0: nothing is open yet (no rclpy context, no file written), so nothing needs
closing. It exits rather than raising: an exception raised in a signal handler lands wherever
the import is, and in a `__del__` or a weakref callback Python prints it ("Exception ignored
in ...", a traceback) and carries on importing.
"""

from __future__ import annotations

import importlib
import os
import signal


def stop_quietly_while_starting(program: str, signals=(signal.SIGINT, signal.SIGTERM), status: int = 0) -> None:
    """Until something replaces them, `signals` end the process at once with one line and `status`."""

    def stop_while_starting(signum: int, frame) -> None:
        os.write(2, f"[INFO] [{program}]: {signal.Signals(signum).name}: stopped while starting\n".encode())
        _kill_children()
        os._exit(status)

    for sig in signals:
        signal.signal(sig, stop_while_starting)


def _kill_children() -> None:
    """End the helpers a library started during the imports: glfw (imported with MuJoCo's
    renderer) runs a Python child to find its library, which outlived a node stopped then and
    printed a BrokenPipeError traceback into its log (CI, under load: 1 run in 468)."""
    me = os.getpid()
    for entry in os.listdir("/proc"):
        try:
            with open(f"/proc/{entry}/stat") as stat:
                parent = int(stat.read().rsplit(")", 1)[1].split()[1])
            if parent == me:
                os.kill(int(entry), signal.SIGKILL)
        except (OSError, ValueError, IndexError):  # not a process, or gone already
            continue


def run_program(program: str) -> int:
    """`program.node`'s main() (sim_node, policy_node, recorder), with SIGINT and SIGTERM during
    its imports a quiet exit 0; its status otherwise."""
    stop_quietly_while_starting(program)
    return importlib.import_module(f"{program}.node").main()
