"""Discovery stays on this host unless the user asks for more (no rclpy needed).

ROS 2 Jazzy discovers peers on the whole subnet by default (ROS_AUTOMATIC_DISCOVERY_RANGE
unset = SUBNET) in domain 0, so a demo started on two laptops in one room would join up.
Every executable of ddpg_ros calls `localhost_by_default()` before rclpy.init: with
ROS_AUTOMATIC_DISCOVERY_RANGE unset it becomes LOCALHOST; a value the user set (SUBNET,
OFF, SYSTEM_DEFAULT, LOCALHOST) is kept, and so is ROS_DOMAIN_ID (0 when unset). To run
across machines: ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET and the same ROS_DOMAIN_ID on each.
"""

from __future__ import annotations

import os

from ddpg_ros.errors import UserInputError

VARIABLE = "ROS_AUTOMATIC_DISCOVERY_RANGE"


def localhost_by_default(environ=None) -> str:
    """Set the discovery range to LOCALHOST where the user did not set one; the range in effect."""
    environ = os.environ if environ is None else environ
    if not environ.get(VARIABLE):
        environ[VARIABLE] = "LOCALHOST"
    return environ[VARIABLE]


def describe(environ=None) -> str:
    environ = os.environ if environ is None else environ
    return f"discovery {environ.get(VARIABLE, 'SUBNET')}, ROS_DOMAIN_ID {environ.get('ROS_DOMAIN_ID') or 0}"


def default_domain() -> int:
    """$ROS_DOMAIN_ID, else one derived from the process id (two runs rarely share it)."""
    value = os.environ.get("ROS_DOMAIN_ID", "")
    if not value:
        return 1 + os.getpid() % 100
    try:
        return int(value)
    except ValueError:
        raise UserInputError(f"ROS_DOMAIN_ID must be an integer, got {value!r}") from None
