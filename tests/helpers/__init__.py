"""What the tests share: ROS node processes and probes (`ros_testing`), recording runs
(`recording_support`), and bags made to order (`bags_support`)."""
