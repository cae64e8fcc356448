"""ROS 2 plumbing shared by the programs: names, QoS, diagnostics, statistics, stamps, the
node main, the lean wait, launch descriptions.

Modules that build or run nodes import rclpy or message packages: loop_qos, diagnostics, stamps,
lean, node_main and parameters. names, stats, discovery, scheduling, launch_description and
fleet_description (a fleet's robots expanded) import without it, so the trainer and plain tools
never need ROS installed; node_start too: it is the node executables' first code, run before
rclpy and torch are imported. launch_actions is what the ROS launch files share and imports
ros2launch, so only `ros2 launch` loads it. No program lives here:
each has a top-level folder of its own (sim_node/, policy_node/, recorder/, launcher/,
latency/, demo/, trainer/).
"""
