"""A fleet for full ROS 2 installs (ros2launch): N loops (sim_node + policy_node in /robot1 ..
/robotN, each its own seed), one recorder of every loop and one learner, `trainer bags --watch`,
whose actors every policy_node takes from /ddpg_ros/actor.

    ros2 launch ddpg_ros fleet.launch.py robots:=4 env_id:=HalfCheetah-v5 rate_hz:=100 bag:=runs/fleet/bag
    ros2 launch ddpg_ros fleet.launch.py robots:=2 namespace:=/lab2 trainer:=false   # the learner elsewhere

It runs launch/fleet.yaml, beside it, as `launcher launch/fleet.yaml --robots N --set ...` does
(ddpg_ros.ros.fleet_description.fleet_specs: each argument is a --set), so both start the same,
signed alike: the learner's key pair is made first where it does not exist.
When a robot's node exits, that robot's other node is stopped and the other robots go on; when
the last robot's, the recorder or the trainer exits, the launch stops, non-zero after an error.
"""

import os

import yaml
from ament_index_python.packages import get_package_prefix
from launch import LaunchDescription
from launch.actions import EmitEvent, ExecuteProcess, LogInfo, OpaqueFunction
from launch.events import matches_action
from launch.events.process import ShutdownProcess
from launch_ros.actions import Node

from ddpg_ros.ros.fleet_description import fleet_specs, launch_arguments, make_missing_signing_keys
from ddpg_ros.ros.launch_actions import (declare, handlers, params_files, performed, refusing_user_errors,
                                         stop_the_launch)
from ddpg_ros.ros.launch_description import parse_description, process_arguments

FLEET_FILE = os.path.join(os.path.dirname(__file__), "fleet.yaml")


def _description():
    with open(FLEET_FILE) as f:
        return parse_description(yaml.safe_load(f))


ARGUMENTS = {**launch_arguments(_description()),
             "params_file": ("", "a ROS parameters YAML for the robots' and the recorder's nodes (/**: or per "
                                 "node), applied after the arguments above: its values win")}


def _action(spec, files: list):
    if spec.process:  # where `ros2 run ddpg_ros trainer` finds it, in either install layout
        executable = os.path.join(get_package_prefix("ddpg_ros"), "lib", "ddpg_ros", spec.executable)
        # The trainer's stop writes its last actor and checkpoint and waits up to 3 s for the actor's
        # acknowledgements: launch's default 5 s before SIGTERM cut it short (exit -15) on this loaded
        # 2-core machine; 60 s, as the demo gives it.
        return ExecuteProcess(cmd=[executable, *process_arguments(spec)], name=spec.name, output="screen",
                              sigterm_timeout="60")
    return Node(package="ddpg_ros", executable=spec.executable, name=spec.name, namespace=spec.namespace,
                parameters=[spec.parameters, *files], remappings=list(spec.remappings.items()),
                arguments=spec.arguments, output="screen")


def _on_exit(spec, partners: list, robots_left: set):
    """A robot's node stops its robot's other node while another robot runs; any other exit is
    stop_the_launch's. The partner's own exit then says nothing: 'stopping /robot1' was said."""
    def on_exit(event, context):
        first_of_its_robot = spec.group in robots_left
        robots_left.discard(spec.group)
        if context.is_shutdown or not spec.group or not robots_left:
            return stop_the_launch(event, context)
        if not first_of_its_robot:
            return None
        return [LogInfo(msg=f"{spec.namespace}/{spec.name} exited with code {event.returncode}; stopping "
                            f"{spec.group}, the other robots go on"),
                *(EmitEvent(event=ShutdownProcess(process_matcher=matches_action(p))) for p in partners)]
    return on_exit


def _fleet(context):
    arg = performed(context, ARGUMENTS)
    files = params_files(arg)
    specs = fleet_specs(_description(), arg)
    made = [LogInfo(msg=line) for line in make_missing_signing_keys(specs)]  # before any node starts
    actions = [_action(spec, files) for spec in specs]
    robots_left = {spec.group for spec in specs if spec.group}
    watched = [handler for spec, action in zip(specs, actions) for handler in handlers(action, _on_exit(
        spec, [a for s, a in zip(specs, actions) if spec.group and s.group == spec.group and a is not action],
        robots_left))]
    return [*made, *actions, *watched]


def generate_launch_description():
    return LaunchDescription([*declare(ARGUMENTS), OpaqueFunction(function=refusing_user_errors(_fleet))])
