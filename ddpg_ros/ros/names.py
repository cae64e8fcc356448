"""Topic and service names of the control loop (no rclpy needed).

Topics and services are relative, so `--ros-args -r __ns:=/robot1` moves a whole loop
into its own namespace; /diagnostics and /clock are global by ROS convention.
"""

OBSERVATION = "observation"
ACTION = "action"
JOINT_STATES = "joint_states"
DIAGNOSTICS = "/diagnostics"
CLOCK = "/clock"
# ros2_control's forward_command_controller takes its commands here (sim_node interface:=ros2_control).
COMMANDS = "forward_command_controller/commands"

# Services are private to the node that offers them (~/reset -> /ns/sim_node/reset).
RESET = "~/reset"
RELOAD = "~/reload"
