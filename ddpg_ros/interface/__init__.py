"""policy_node's interface to a robot through standard messages, in one place: the interface
file (`file`: which topics make the actor's input and where its action goes, read and checked),
message classes by type name (`message_types`), the observation composed from those messages and
the command built (`messages`), and the interface file written for an env (`for_env`: a gymnasium
MuJoCo env, probed) or a task (`for_task`: read from its layout). No node and no rclpy: the
trainer reads robot logs with it, `trainer interface` and `latency` write files with it.

It imports below itself only (`ros.names` for the topic names, `task`, `envs`, `joints`);
nothing in `ros/` or `task/` imports it back."""
