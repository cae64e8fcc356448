"""The control loop for full ROS 2 installs (ros2launch):

    ros2 launch launch/loop.launch.py checkpoint:=/path/actor.safetensors env_id:=HalfCheetah-v5 namespace:=/robot1

Pip installs have no ros2launch; `launcher launch/loop.yaml` does the same there.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue


def generate_launch_description():
    args = {
        "checkpoint": ("", "actor checkpoint (actor.safetensors) for policy_node"),
        "env_id": ("HalfCheetah-v5", "gymnasium env id"),
        "mode": ("realtime", "realtime | lockstep"),
        "rate_hz": ("100.0", "loop rate in realtime mode; 0 = 1/env.dt"),
        "fallback": ("hold", "hold | zero"),
        "exploration": ("none", "none | gaussian | ou | param"),
        "exploration_sigma": ("0.1", "exploration noise scale"),
        "namespace": ("", "namespace of both nodes, e.g. /robot1"),
    }
    declared = [DeclareLaunchArgument(k, default_value=v, description=d) for k, (v, d) in args.items()]
    c = {k: LaunchConfiguration(k) for k in args}
    policy = Node(
        package="ddpg_ros", executable="policy_node", name="policy_node", namespace=c["namespace"],
        output="screen",
        parameters=[{
            "checkpoint": c["checkpoint"],
            "exploration": c["exploration"],
            "exploration_sigma": ParameterValue(c["exploration_sigma"], value_type=float),
        }],
    )
    sim = Node(
        package="ddpg_ros", executable="sim_node", name="sim_node", namespace=c["namespace"],
        output="screen",
        parameters=[{
            "env_id": c["env_id"],
            "mode": c["mode"],
            "rate_hz": ParameterValue(c["rate_hz"], value_type=float),
            "fallback": c["fallback"],
        }],
    )
    return LaunchDescription([*declared, policy, sim])
