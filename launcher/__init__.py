"""`launcher`: the nodes of a launch description as child processes, for pip installs where
ros2launch is not available (no rclpy needed)."""
