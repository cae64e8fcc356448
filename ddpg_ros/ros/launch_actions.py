"""What launch/loop.launch.py and launch/fleet.launch.py share (ros2launch only: this module imports
`launch`, which pip installs lack; nothing else imports it).

It lives in the package, not beside the launch files, because `ros2 launch` loads a launch file
by its path without putting its folder on sys.path, while ddpg_ros is importable wherever the
launch files are installed (share/ddpg_ros/launch of a colcon install and of `make setup`'s).
"""

from __future__ import annotations

from launch.actions import DeclareLaunchArgument, Shutdown
from launch.substitutions import LaunchConfiguration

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
    """The argument `name` of `performed`'s answer as a float, or an error that names it (launch
    prints it as the one line of "Caught exception in launch"; float's own names only the text)."""
    try:
        return float(arguments[name])
    except ValueError:
        raise ValueError(f"launch argument {name}:={arguments[name]} is not a number") from None


def stop_the_launch(event, context):
    """An exit ends the launch; an error exit also makes `ros2 launch` exit non-zero (launch
    returns 1 when an event handler raises). An exit while the launch already shuts down asks
    for nothing more: a second Shutdown fails in launch_ros ("Cannot shutdown a ROS adapter that
    is not running", and exit 1 after a Ctrl-C of managed:=true, where one node exits after it)."""
    name = event.action.name
    stopped = event.returncode in (0, None) or (context.is_shutdown and event.returncode == INTERRUPTED)
    if not stopped:
        raise RuntimeError(f"{name} exited with code {event.returncode}; the launch is stopped")
    return None if context.is_shutdown else [Shutdown(reason=f"{name} exited")]
