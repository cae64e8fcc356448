"""A node told `use_sim_time:=true` with nothing publishing /clock says so.

Its ROS time then stays 0 until a clock comes: sim_node stamps its observations 0, and
policy_node's max_observation_age compares those stamps with a 0 clock, so no observation is
ever too old. Both went unnoticed before (loop.launch.py use_sim_time:=true without
publish_clock:=true). A /clock publisher from another process may take a moment to be
discovered, so the node looks every CHECK_PERIOD_S (steady time: its ROS time is the thing in
doubt) and warns once the first look finds none; it says so again when one appears.
"""

from __future__ import annotations

from rclpy.clock import Clock, ClockType

from ddpg_ros.ros.names import CLOCK

CHECK_PERIOD_S = 3.0


def watch_for_a_clock(node) -> None:
    """Where `node` has use_sim_time true: a steady timer that looks for a /clock publisher."""
    if not node.get_parameter("use_sim_time").value:
        return
    warned = False

    def look() -> None:
        nonlocal warned
        if node.count_publishers(CLOCK) == 0:
            if not warned:
                node.get_logger().warning(
                    f"use_sim_time is true and nothing publishes {CLOCK}: this node's time stays 0 (stamps 0, "
                    "observation ages unchecked) until something does; sim_node publishes it with "
                    "publish_clock:=true")
                warned = True
            return
        if warned:
            node.get_logger().info(f"{CLOCK} is published now: this node runs on simulated time")
        timer.cancel()

    timer = node.create_timer(CHECK_PERIOD_S, look, clock=Clock(clock_type=ClockType.STEADY_TIME))
