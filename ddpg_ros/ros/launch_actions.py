"""What launch/loop.launch.py and launch/fleet.launch.py share (ros2launch only: this module imports
`launch`, which pip installs lack; nothing else imports it).

It lives in the package, not beside the launch files, because `ros2 launch` loads a launch file
by its path without putting its folder on sys.path, while ddpg_ros is importable wherever the
launch files are installed (share/ddpg_ros/launch of a colcon install and of `make setup`'s).
"""

from __future__ import annotations

import asyncio
import logging

import launch.logging
from launch.actions import DeclareLaunchArgument, RegisterEventHandler, Shutdown
from launch.event_handlers import OnProcessExit, OnProcessStart
from launch.substitutions import LaunchConfiguration

from ddpg_ros.errors import UserInputError
from ddpg_ros.ros.launch_description import LaunchError
from ddpg_ros.user_files import read_yaml_file, user_path

# An exit code that is a stop, not a failure, while the launch shuts down: 128 + SIGINT, which
# `trainer` returns when Ctrl-C interrupts it.
INTERRUPTED = 130


def is_true(text: str) -> bool:
    return text.lower() in ("true", "1", "yes")


def declare(arguments: dict[str, tuple[str, str]]) -> list[DeclareLaunchArgument]:
    """One DeclareLaunchArgument per `name: (default, description)`."""
    return [DeclareLaunchArgument(name, default_value=default, description=text)
            for name, (default, text) in arguments.items()]


def performed(context, arguments: dict) -> dict[str, str]:
    """Each declared argument's value as given (or its default)."""
    return {name: LaunchConfiguration(name).perform(context) for name in arguments}


def number(arguments: dict[str, str], name: str) -> float:
    """The argument `name` of `performed`'s answer as a float, or an error that names it
    (refusing_user_errors' one line; float's own names only the text)."""
    try:
        return float(arguments[name])
    except ValueError:
        raise LaunchError(f"launch argument {name}:={arguments[name]} is not a number") from None


def params_files(arguments: dict[str, str]) -> list[str]:
    """The `params_file` argument as the nodes' parameters files: none, or one that is a YAML
    file, else a UserInputError naming it. launch_ros only warned of a path that is no file
    ('Parameter file path is not a file: nope.yaml') and the nodes ran on their defaults."""
    if not arguments["params_file"]:
        return []
    read_yaml_file(arguments["params_file"], "launch argument params_file")
    return [str(user_path(arguments["params_file"], "launch argument params_file"))]


def refusing_user_errors(function):
    """An OpaqueFunction's `function`, whose UserInputError (a launch argument it cannot use) is
    one line, `[ERROR] [launch.user]: launch argument rate_hz:=fast is not a number`, and `ros2
    launch`'s exit 1 with nothing started. Raised, it read as a bug: `[ERROR] [launch]: Caught
    exception in launch (see debug for traceback): ...`."""
    def performed_or_refused(context):
        try:
            return function(context)
        except UserInputError as exc:
            launch.logging.get_logger("launch.user").error(str(exc))
            fail_the_launch(str(exc))
            return [Shutdown(reason=str(exc))]
    return performed_or_refused


# The status every ddpg_ros program exits with after a mistake of the user's, which it has said in
# one line (`[FATAL] [sim_node]: task 'nope.yaml': no such file or directory`).
USER_ERROR = 2


def stop_the_launch(event, context):
    """An exit ends the launch; an error exit also makes `ros2 launch` exit non-zero. An exit
    while the launch already shuts down asks for nothing more: a second Shutdown fails in
    launch_ros ("Cannot shutdown a ROS adapter that is not running", and exit 1 after a Ctrl-C of
    managed:=true, where one node exits after it)."""
    name = event.action.name
    stopped = event.returncode in (0, None) or (context.is_shutdown and event.returncode == INTERRUPTED)
    if not stopped:
        fail_the_launch(f"{name} exited with code {event.returncode}")
    return None if context.is_shutdown else [Shutdown(reason=f"{name} exited")]


def fail_the_launch(reason: str) -> None:
    """`ros2 launch` will exit 1, and nothing more is said: the process has said why (a user's
    mistake in one line) or launch has (`process has died [pid, exit code, cmd]`). Raising here,
    as this did, made launch exit 1 with a third line that reads like a bug in the launch file,
    `[ERROR] [launch]: Caught exception in launch (see debug for traceback): sim_node-2 exited
    with code 2; the launch is stopped`. LaunchService counts any error its event loop's exception
    handler is told of (its `_on_exception`: 'make sure we return non-0 when there are errors');
    asyncio's logger, which would print the reason, is muted for the call."""
    asyncio_log = logging.getLogger("asyncio")
    muted, asyncio_log.disabled = asyncio_log.disabled, True
    try:
        asyncio.get_running_loop().call_exception_handler({"message": reason})
    finally:
        asyncio_log.disabled = muted


class _SaidAlready(logging.Filter):
    """Keeps launch's `process has died [pid P, exit code 2, cmd '...']` of our processes off the
    screen (the launch's log file keeps it): their own line said what was wrong."""

    def __init__(self):
        super().__init__()
        self.processes: set[str] = set()

    def filter(self, record: logging.LogRecord) -> bool:
        return not (record.name in self.processes and record.getMessage().startswith("process has died")
                    and f", exit code {USER_ERROR}," in record.getMessage())


_said_already = _SaidAlready()


def handlers(action, on_exit) -> list[RegisterEventHandler]:
    """What every process of a launch file here is watched by: `on_exit` when it exits, and
    quiet_user_errors when it starts."""
    return [RegisterEventHandler(OnProcessExit(target_action=action, on_exit=on_exit)),
            RegisterEventHandler(OnProcessStart(target_action=action, on_start=quiet_user_errors))]


def quiet_user_errors(event, context) -> None:
    """A process of ours has started: a user error it exits with is its own one line on the
    screen (_SaidAlready)."""
    screen = launch.logging.launch_config.get_screen_handler()
    if _said_already not in screen.filters:
        screen.addFilter(_said_already)
    _said_already.processes.add(event.process_name)
