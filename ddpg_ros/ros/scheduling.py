"""SCHED_FIFO for a loop's processes, asked for through $DDPG_ROS_RT_PRIORITY (no rclpy needed)."""

from __future__ import annotations

import os

PRIORITY_VARIABLE = "DDPG_ROS_RT_PRIORITY"


def realtime_priority_from_env(environ=None) -> str:
    """SCHED_FIFO at the priority in $DDPG_ROS_RT_PRIORITY (1..99) for this process, before
    rclpy creates its threads (they inherit it: the DDS receive threads, which hand over each
    message, matter as much as the main thread). Unset or 0: nothing changes. Needs
    CAP_SYS_NICE or an RLIMIT_RTPRIO; without them it says so and the node runs as before.
    On a loaded machine this is what keeps the loop's tail off other processes' time slices.
    Returns a line for the log."""
    environ = os.environ if environ is None else environ
    value = environ.get(PRIORITY_VARIABLE, "").strip()
    if not value or value == "0":
        return "scheduling: default (set DDPG_ROS_RT_PRIORITY=1..99 for SCHED_FIFO)"
    try:
        priority = int(value)
        if not 1 <= priority <= 99:
            raise ValueError
    except ValueError:
        return f"scheduling: default ({PRIORITY_VARIABLE}={value!r} is not 1..99)"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        return f"scheduling: default (SCHED_FIFO {priority} not permitted: {exc})"
    return f"scheduling: SCHED_FIFO priority {priority}"
