"""`recorder`: the loop's topics, as serialized messages, into a rosbag2 bag (MCAP)."""
