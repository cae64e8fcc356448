"""The control loop for full ROS 2 installs (ros2launch): sim_node, policy_node, and with
record:=true the recorder.

    ros2 launch ddpg_ros loop.launch.py checkpoint:=/path/actor.safetensors env_id:=HalfCheetah-v5 \
        namespace:=/robot1 rate_hz:=100 record:=true bag:=runs/robot1/bag params_file:=my.yaml
    ros2 launch ddpg_ros loop.launch.py checkpoint:=actor.safetensors publish_clock:=true use_sim_time:=true
    ros2 launch ddpg_ros loop.launch.py checkpoint:=actor.safetensors interface:=cheetah.yaml managed:=true
    ros2 launch ddpg_ros loop.launch.py checkpoint:=actor.safetensors interface:=robot.yaml sim:=false

`make setup` installs this file into share/ddpg_ros/launch/. Pip installs have no ros2launch;
`launcher launch/loop.yaml` does the same there. When any node of the loop exits, the launch
stops the others; when one exits with an error (a missing checkpoint: exit 2), the launch
ends with a non-zero status too. The arguments' defaults are the nodes' own (sim_node's
Pendulum-v1 at its real time, 1/env.dt), so that a value means the same here as in `ros2 run`.
"""

from launch import LaunchDescription
from launch.actions import EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.events import matches_action
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from lifecycle_msgs.msg import Transition

from ddpg_ros.ros.launch_actions import (declare, handlers, is_true, number, params_files, performed,
                                         refusing_user_errors, stop_the_launch)

ARGUMENTS = {
    "checkpoint": ("", "actor checkpoint (actor.safetensors) for policy_node; required"),
    "env_id": ("Pendulum-v1", "gymnasium env id, or a task file (.yaml)"),
    "mode": ("realtime", "realtime | lockstep"),
    "rate_hz": ("0.0", "loop rate in realtime mode; 0 = 1/env.dt, the env's real time (HalfCheetah-v5: 20 Hz)"),
    "fallback": ("hold", "hold | zero"),
    "exploration": ("none", "none | gaussian | ou | param"),
    "exploration_sigma": ("0.1", "exploration noise scale"),
    "namespace": ("", "namespace of the loop's nodes, e.g. /robot1"),
    "record": ("false", "true: the recorder too, and the sim waits for it (every message from the first)"),
    "bag": ("", "the recorder's output directory ('' = rosbag2_<date>-<time>)"),
    "interface": ("", "policy_node's interface file (standard topics in, a ros2_control command out, see "
                      "`trainer interface`); sim_node then speaks ros2_control: joint_states out, "
                      "forward_command_controller/commands in"),
    "sim": ("true", "false: no sim_node (a robot, or another simulator, publishes and takes the topics)"),
    "managed": ("false", "true: policy_node is a lifecycle node (ros2 lifecycle set /policy_node ...)"),
    "autostart": ("true", "with managed:=true: configure and activate policy_node as soon as it is up"),
    "publish_clock": ("false", "true: sim_node publishes its simulated time on /clock and stamps with it"),
    "use_sim_time": ("false", "true: every node of the launch takes its time from /clock (publish_clock:=true, or "
                              "with sim:=false another simulator's); a node that finds no /clock publisher says so"),
    "params_file": ("", "a ROS parameters YAML for the loop's nodes (/**: or per node), applied after the "
                        "arguments above: its values win"),
}


def _policy(arg: dict, common: dict, files: list) -> tuple:
    """(policy_node, what starts it): a plain node, or a lifecycle node that autostart
    configures and then activates (once configuring ends in inactive, so not after a deactivate)."""
    parameters = [{"checkpoint": arg["checkpoint"], "exploration": arg["exploration"],
                   "exploration_sigma": number(arg, "exploration_sigma"), "interface": arg["interface"],
                   "managed": is_true(arg["managed"]), "use_sim_time": is_true(arg["use_sim_time"])}, *files]
    if not is_true(arg["managed"]):
        return Node(package="ddpg_ros", executable="policy_node", name="policy_node", **common,
                    parameters=parameters), []
    node = LifecycleNode(package="ddpg_ros", executable="policy_node", name="policy_node", **common,
                         parameters=parameters)
    if not is_true(arg["autostart"]):
        return node, []

    def transition(transition_id: int) -> EmitEvent:
        return EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(node), transition_id=transition_id))

    return node, [transition(Transition.TRANSITION_CONFIGURE), RegisterEventHandler(OnStateTransition(
        target_lifecycle_node=node, start_state="configuring", goal_state="inactive",
        entities=[transition(Transition.TRANSITION_ACTIVATE)]))]


def _nodes(context):
    arg = performed(context, ARGUMENTS)
    record = is_true(arg["record"])
    files = params_files(arg)
    common = {"namespace": arg["namespace"], "output": "screen"}
    policy, start_policy = _policy(arg, common, files)
    nodes = [policy]
    if is_true(arg["sim"]):
        nodes.append(Node(package="ddpg_ros", executable="sim_node", name="sim_node", **common, parameters=[
            {"env_id": arg["env_id"], "mode": arg["mode"], "rate_hz": number(arg, "rate_hz"),
             "fallback": arg["fallback"], "wait_for_recorder": record, "publish_clock": is_true(arg["publish_clock"]),
             "use_sim_time": is_true(arg["use_sim_time"]), "interface": "ros2_control" if arg["interface"] else "ddpg_ros"},
            *files]))
    if record:  # first, so that it is subscribed before the loop's first message
        nodes.insert(0, Node(package="ddpg_ros", executable="recorder", name="recorder", **common,
                             parameters=[{"output": arg["bag"], "use_sim_time": is_true(arg["use_sim_time"])}, *files]))
    watched = [handler for node in nodes for handler in handlers(node, stop_the_launch)]
    return [*nodes, *watched, *start_policy]


def generate_launch_description():
    return LaunchDescription([*declare(ARGUMENTS), OpaqueFunction(function=refusing_user_errors(_nodes))])
