"""The algorithm: DDPG's configuration, networks, agent, optimiser, replay, noise, and the
deployed policy with its checkpoint format. Needs torch (except `config`), never rclpy."""
