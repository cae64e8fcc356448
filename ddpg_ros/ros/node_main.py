"""The `main()` shared by the node executables: init, run, clean exit codes.

Exit codes: 0 after a requested stop (SIGINT, a finished run), 2 for a configuration the
node cannot run with (unknown env id, unreadable checkpoint, bad parameter), 1 otherwise.
"""

from __future__ import annotations

import os
import sys
from typing import Callable

import rclpy
from rclpy.executors import ExternalShutdownException

from ddpg_ros.ros.discovery import localhost_by_default
from ddpg_ros.ros.lean import realtime_priority_from_env


class ConfigError(ValueError):
    """A parameter value the node cannot run with; the message says which and why."""


def run_node(make_node: Callable, args: list[str] | None = None) -> int:
    from ddpg_ros.checkpoint import CheckpointError
    from ddpg_ros.envs import EnvError

    localhost_by_default()  # discovery stays on this host unless the user set a range
    scheduling = realtime_priority_from_env()  # before rclpy.init: its threads inherit it
    rclpy.init(args=sys.argv if args is None else args)
    node = None
    code = 0
    try:
        node = make_node()
        node.get_logger().info(scheduling)
        node.run()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ConfigError, EnvError, CheckpointError) as exc:
        # A bad configuration is the user's to fix: one clear line, no traceback.
        name = node.get_name() if node is not None else os.path.basename(sys.argv[0])
        print(f"[FATAL] [{name}]: {exc}", file=sys.stderr, flush=True)
        code = 2
    except Exception:
        # A SIGINT shuts the context down under a running lean loop (ddpg_ros.ros.lean): the
        # next rcl call fails with "context is not valid". That is a requested stop.
        if node is None or rclpy.ok(context=node.context):
            raise
    finally:
        if node is not None:
            try:
                node.close()
            except Exception as exc:  # closing must not hide the original exit reason
                print(f"error while closing: {exc!r}", file=sys.stderr)
            try:
                node.destroy_node()
            except Exception:
                pass
        if rclpy.ok():
            rclpy.shutdown()
    return code


def declare(node, name: str, default, description: str):
    """Declare a ROS parameter with a description and return its value."""
    from rcl_interfaces.msg import ParameterDescriptor

    return node.declare_parameter(name, default, ParameterDescriptor(description=description)).value
