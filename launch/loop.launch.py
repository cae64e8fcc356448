"""The control loop for full ROS 2 installs (ros2launch): sim_node, policy_node, and with
record:=true the recorder.

    ros2 launch ddpg_ros loop.launch.py checkpoint:=/path/actor.safetensors env_id:=HalfCheetah-v5 \
        namespace:=/robot1 rate_hz:=100 record:=true bag:=runs/robot1/bag params_file:=my.yaml

`make setup` installs this file into share/ddpg_ros/launch/. Pip installs have no ros2launch;
`launcher launch/loop.yaml` does the same there. When any node of the loop exits, the launch
stops the others; when one exits with an error (a missing checkpoint: exit 2), the launch
ends with a non-zero status too.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, RegisterEventHandler, Shutdown
from launch.event_handlers import OnProcessExit
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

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


def _nodes(context):
    arg = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    record = arg["record"].lower() in ("true", "1", "yes")
    files = [arg["params_file"]] if arg["params_file"] else []
    common = {"namespace": arg["namespace"], "output": "screen"}
    policy = Node(package="ddpg_ros", executable="policy_node", name="policy_node", **common, parameters=[
        {"checkpoint": arg["checkpoint"], "exploration": arg["exploration"],
         "exploration_sigma": float(arg["exploration_sigma"])}, *files])
    sim = Node(package="ddpg_ros", executable="sim_node", name="sim_node", **common, parameters=[
        {"env_id": arg["env_id"], "mode": arg["mode"], "rate_hz": float(arg["rate_hz"]),
         "fallback": arg["fallback"], "wait_for_recorder": record}, *files])
    nodes = [policy, sim]
    if record:  # first, so that it is subscribed before the loop's first message
        nodes.insert(0, Node(package="ddpg_ros", executable="recorder", name="recorder", **common,
                             parameters=[{"output": arg["bag"]}, *files]))
    handlers = [RegisterEventHandler(OnProcessExit(target_action=node, on_exit=_stop_the_loop)) for node in nodes]
    return [*nodes, *handlers]


def generate_launch_description():
    declared = [DeclareLaunchArgument(name, default_value=default, description=text)
                for name, (default, text) in ARGUMENTS.items()]
    return LaunchDescription([*declared, OpaqueFunction(function=_nodes)])
