"""ROS 2 plumbing shared by the nodes: names, QoS, diagnostics, statistics, the pip launcher.

Only the modules that run nodes import rclpy (qos, diagnostics, node_main); names, stats
and launcher import without it, so the trainer and plain tools never need ROS installed.
"""
