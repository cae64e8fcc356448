"""The control loop for full ROS 2 installs (ros2launch): sim_node, policy_node, and with
record:=true the recorder.

    ros2 launch ddpg_ros loop.launch.py checkpoint:=/path/actor.safetensors env_id:=HalfCheetah-v5 \
        namespace:=/robot1 rate_hz:=100 record:=true bag:=runs/robot1/bag params_file:=my.yaml
    ros2 launch ddpg_ros loop.launch.py checkpoint:=actor.safetensors interface:=cheetah.yaml managed:=true
    ros2 launch ddpg_ros loop.launch.py checkpoint:=actor.safetensors interface:=robot.yaml sim:=false

`make setup` installs this file into share/ddpg_ros/launch/. Pip installs have no ros2launch;
`launcher launch/loop.yaml` does the same there. When any node of the loop exits, the launch
stops the others; when one exits with an error (a missing checkpoint: exit 2), the launch
ends with a non-zero status too.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler, Shutdown
from launch.event_handlers import OnProcessExit
from launch.events import matches_action
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from lifecycle_msgs.msg import Transition

ARGUMENTS = {
    "checkpoint": ("", "actor checkpoint (actor.safetensors) for policy_node; required"),
    "env_id": ("HalfCheetah-v5", "gymnasium env id"),
    "mode": ("realtime", "realtime | lockstep"),
    "rate_hz": ("100.0", "loop rate in realtime mode; 0 = 1/env.dt"),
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
    "params_file": ("", "a ROS parameters YAML for the loop's nodes (/**: or per node), applied after the "
                        "arguments above: its values win"),
}


def _stop_the_loop(event, context):
    """Any node's exit ends the loop; an error exit also makes `ros2 launch` exit non-zero
    (launch returns 1 when an event handler raises)."""
    name = event.action.name
    if event.returncode not in (0, None):
        raise RuntimeError(f"{name} exited with code {event.returncode}; the loop is stopped")
    return [Shutdown(reason=f"{name} exited")]


def _is_true(text: str) -> bool:
    return text.lower() in ("true", "1", "yes")


def _policy(arg: dict, common: dict, files: list) -> tuple:
    """(policy_node, what starts it): a plain node, or a lifecycle node that autostart
    configures and then activates (once configuring ends in inactive, so not after a deactivate)."""
    parameters = [{"checkpoint": arg["checkpoint"], "exploration": arg["exploration"],
                   "exploration_sigma": float(arg["exploration_sigma"]), "interface": arg["interface"],
                   "managed": _is_true(arg["managed"])}, *files]
    if not _is_true(arg["managed"]):
        return Node(package="ddpg_ros", executable="policy_node", name="policy_node", **common,
                    parameters=parameters), []
    node = LifecycleNode(package="ddpg_ros", executable="policy_node", name="policy_node", **common,
                         parameters=parameters)
    if not _is_true(arg["autostart"]):
        return node, []

    def transition(transition_id: int) -> EmitEvent:
        return EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(node), transition_id=transition_id))

    return node, [transition(Transition.TRANSITION_CONFIGURE), RegisterEventHandler(OnStateTransition(
        target_lifecycle_node=node, start_state="configuring", goal_state="inactive",
        entities=[transition(Transition.TRANSITION_ACTIVATE)]))]


def _nodes(context):
    arg = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    record = _is_true(arg["record"])
    files = [arg["params_file"]] if arg["params_file"] else []
    common = {"namespace": arg["namespace"], "output": "screen"}
    policy, start_policy = _policy(arg, common, files)
    nodes = [policy]
    if _is_true(arg["sim"]):
        nodes.append(Node(package="ddpg_ros", executable="sim_node", name="sim_node", **common, parameters=[
            {"env_id": arg["env_id"], "mode": arg["mode"], "rate_hz": float(arg["rate_hz"]),
             "fallback": arg["fallback"], "wait_for_recorder": record,
             "interface": "ros2_control" if arg["interface"] else "ddpg_ros"}, *files]))
    if record:  # first, so that it is subscribed before the loop's first message
        nodes.insert(0, Node(package="ddpg_ros", executable="recorder", name="recorder", **common,
                             parameters=[{"output": arg["bag"]}, *files]))
    handlers = [RegisterEventHandler(OnProcessExit(target_action=node, on_exit=_stop_the_loop)) for node in nodes]
    return [*nodes, *handlers, *start_policy]


def generate_launch_description():
    declared = [DeclareLaunchArgument(name, default_value=default, description=text)
                for name, (default, text) in ARGUMENTS.items()]
    return LaunchDescription([*declared, OpaqueFunction(function=_nodes)])
