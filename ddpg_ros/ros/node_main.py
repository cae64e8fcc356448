"""The `main()` shared by the node executables: init, run, clean exit codes.

Exit codes: 0 after a requested stop (SIGINT, a finished run), 2 for a configuration the
node cannot run with (a --ros-args rule rcl cannot parse, unknown env id, unreadable checkpoint,
bad parameter), 1 otherwise.
"""

from __future__ import annotations

import os
import re
import signal
import sys
from typing import Callable

import rclpy
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args

from ddpg_ros.errors import UserInputError
from ddpg_ros.parameter_spec import usage
from ddpg_ros.ros.discovery import localhost_by_default
from ddpg_ros.ros.scheduling import realtime_priority_from_env
from ddpg_ros.ros.sim_time import watch_for_a_clock


class StopSignal:
    """SIGINT and SIGTERM as a flag that a node's loop polls between waits (every loop
    waits with a timeout). The loop ends the step it is in, and the node closes on its own
    thread with its context still valid. rclpy's own handlers instead shut the context
    down from another thread, under a wait set or a `take` that may be running: a race
    that can crash the process, and it loses what subscription queues still hold."""

    def __init__(self):
        self.signum: int | None = None

    def install(self) -> "StopSignal":
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._on_signal)
        return self

    def _on_signal(self, signum, frame) -> None:
        self.signum = signum

    def __bool__(self) -> bool:
        return self.signum is not None


class RosArgumentsError(UserInputError):
    """A `--ros-args` rule rcl cannot parse: a missing or malformed --params-file, `-p NAME`
    without `:=VALUE`, a remap without `:=`."""


# rcl's reason, e.g. "Couldn't parse params file: '--params-file x.yaml'. Error: Error opening
# YAML file, at /project/src/parser.c:271, at ...": what, the argument, why, then C locations.
_RCL_PARSE_ERROR = re.compile(r"Couldn't parse (?P<what>[^:]+): '(?P<argument>.*?)'\. Error: (?P<why>.*?)"
                              r"(?:,\s*at \S+:\d+)*\s*$", re.DOTALL)
_RULE_HINTS = {"parameter override rule": " (write -p NAME:=VALUE)", "remap rule": " (write -r FROM:=TO)"}


def check_ros_arguments(args: list[str]) -> None:
    """Raise RosArgumentsError, naming the argument, for a `--ros-args` rule rcl refuses.

    rcl parses the same rules again in rclpy.init, but there a refusal is an RCLError (a 15-line
    traceback, exit 1) after an `[ERROR] [rcl]: Failed to parse global arguments` line of its own;
    parsing them here first logs nothing.
    """
    try:
        remove_ros_args(args)
    except _rclpy.RCLError as exc:
        found = _RCL_PARSE_ERROR.search(str(exc))
        if found is None:
            raise
        why = " ".join(found["why"].split())
        hint = _RULE_HINTS.get(found["what"], "")
        raise RosArgumentsError(f"--ros-args: cannot use {found['what']} '{found['argument']}': {why}{hint}") from None


def init_without_signal_handlers(args: list[str] | None) -> StopSignal:
    """rclpy.init for a node executable, with our StopSignal in place of rclpy's handlers."""
    args = sys.argv if args is None else args
    check_ros_arguments(args)
    stop = StopSignal().install()
    localhost_by_default()  # discovery stays on this host unless the user set a range
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    return stop


def wants_help(args: list[str]) -> bool:
    """-h/--help among the program's own arguments (not inside --ros-args ... --)."""
    own = args[1:args.index("--ros-args")] if "--ros-args" in args else args[1:]
    return "-h" in own or "--help" in own


def print_usage(make_node: Callable) -> None:
    prog = os.path.basename(sys.argv[0])
    doc = sys.modules[make_node.__module__].__doc__ or ""
    try:
        print(usage(prog, doc.split("\n\n")[0].strip(), make_node.PARAMETERS_CLASS.specs()), flush=True)
    except BrokenPipeError:  # `sim_node --help | head`
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())


def run_node(make_node: Callable, args: list[str] | None = None, realtime: bool = True) -> int:
    """Make the node, `node.run(stop)` until a signal or its end, then `node.close()`.

    `--help` prints the node's parameters (its PARAMETERS_CLASS) instead. `realtime`: take $DDPG_ROS_RT_PRIORITY's
    SCHED_FIFO (the loop's nodes; the recorder stays at the default priority). Exit code 2
    for a user's mistake (one line, no traceback), 1 when closing failed (a file not
    written), else 0.
    """
    if wants_help(sys.argv if args is None else args):
        print_usage(make_node)
        return 0
    scheduling = realtime_priority_from_env() if realtime else ""  # before rclpy.init: its threads inherit it
    node = None
    code = 0
    try:
        stop = init_without_signal_handlers(args)
        node = make_node()
        watch_for_a_clock(node)
        if scheduling:
            node.get_logger().info(scheduling)
        node.run(stop)
    except UserInputError as exc:  # a bad --ros-args rule, parameter, env id or checkpoint
        name = node.get_name() if node is not None else os.path.basename(sys.argv[0])
        print(f"[FATAL] [{name}]: {exc}", file=sys.stderr, flush=True)
        code = 2
    finally:
        if node is not None:
            try:
                node.close()
            except Exception as exc:  # closing must not hide the original exit reason
                print(f"[{node.get_name()}] error while closing: {exc!r}", file=sys.stderr, flush=True)
                code = code or 1
            try:
                node.destroy_node()
            except Exception:
                pass
        if rclpy.ok():
            rclpy.shutdown()
        # Stopped: a later SIGINT or SIGTERM asks for nothing more. Python resets its handlers to
        # the default as it finalizes, so one arriving then (`ros2 launch` sends its own SIGINT
        # after the terminal's Ctrl-C reached the whole group) killed the node: exit -2, which
        # launch reports as an error. An ignored signal stays ignored through finalization.
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)
    return code
