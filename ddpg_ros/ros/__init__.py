"""ROS 2 plumbing shared by the programs: names, QoS, diagnostics, statistics, stamps, the
node main, the lean wait, launch descriptions.

Modules that build or run nodes import rclpy or message packages: loop_qos, diagnostics, stamps,
lean, node_main and parameters. names, stats, discovery, scheduling and launch_description import
without it, so the trainer and plain tools never need ROS installed. No program lives here:
each has a top-level folder of its own (sim_node/, policy_node/, recorder/, launcher/,
latency/, demo/, trainer/).
"""
