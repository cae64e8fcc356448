"""Topic and service names of the control loop (no rclpy needed).

Topics and services are relative, so `--ros-args -r __ns:=/robot1` moves a whole loop
into its own namespace; /diagnostics and /clock are global by ROS convention, and so is the
actor topic, which every loop of a fleet shares.
"""

OBSERVATION = "observation"
ACTION = "action"
JOINT_STATES = "joint_states"
DIAGNOSTICS = "/diagnostics"
CLOCK = "/clock"
# A fleet's actors: global, as every loop takes the one learner's (trainer --publish-actor,
# policy_node actor_topic; ddpg_ros_msgs/Policy with loop_qos.ACTOR_QOS).
ACTOR_TOPIC = "/ddpg_ros/actor"
# ros2_control's forward_command_controller takes its commands here (sim_node interface:=ros2_control).
COMMANDS = "forward_command_controller/commands"

# Services are private to the node that offers them (~/reset -> /ns/sim_node/reset).
RESET = "~/reset"
RELOAD = "~/reload"
