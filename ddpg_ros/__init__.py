"""ddpg_ros: DDPG (Lillicrap et al., 2015) for ROS 2 control loops.

The algorithm, replay, noise and checkpoint modules import without rclpy, so the
trainer runs wherever torch and gymnasium do.
"""

__version__ = "0.1.0"
