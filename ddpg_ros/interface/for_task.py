"""The policy_node interface file for a task: the topics sim_node's ros2_control face publishes
for it, in the task's observation order, and the command its action goes out on.

Each `joints` entry is one sensor_msgs/JointState source on joint_states (the model's joint
names, position or velocity); each sensor is a std_msgs/Float64MultiArray on sensors/<name>
carrying all its values; the action is one Float64MultiArray on
forward_command_controller/commands, naming the joint each of the task's actuators drives.
Topic names are relative, so a namespace moves the whole loop.
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING

import gymnasium as gym

from ddpg_ros.joints import MujocoJoints
from ddpg_ros.interface.file import FLOAT64_ARRAY, JOINT_STATE, Interface, Sink, Source
from ddpg_ros.ros.names import COMMANDS, JOINT_STATES
from ddpg_ros.task.task_file import TaskError

if TYPE_CHECKING:  # layout imports mujoco (0.3 s): trainer --help, which imports this, need not pay it
    from ddpg_ros.task.layout import ObservationPart

SENSORS_NAMESPACE = "sensors"
TOPIC_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")  # rcl's rule for one token of a topic name
JOINT_FIELDS = {"qpos": "position", "qvel": "velocity"}  # ObservationPart.source -> JointState field


def sensor_topic(name: str) -> str:
    """sensors/<name>; a TaskError if <name> cannot be part of a ROS topic name."""
    if not TOPIC_TOKEN.fullmatch(name):
        raise TaskError(f"sensor {name!r} cannot be published on {SENSORS_NAMESPACE}/{name}: a ROS topic name "
                        "takes letters, digits and _ only, not a digit first; rename the sensor in the MJCF")
    return f"{SENSORS_NAMESPACE}/{name}"


def interface_for_task(env: gym.Env) -> Interface:
    """The interface file of a task env (ddpg_ros.task.env.TaskEnv, wrapped or not): act once per
    joint_states, or per message of the first sensor when the task observes no joints."""
    base = env.unwrapped
    sources = tuple(source for part in base.layout.observation for source in _sources(part))
    actuated = MujocoJoints.of_env(env).actuated_joint_names()
    sink = Sink(COMMANDS, FLOAT64_ARRAY, joints=tuple(actuated[a] for a in base.layout.actuator_ids))
    # policy_node refuses a trigger that is none of its inputs: a sensors-only task has no joint_states source
    trigger = JOINT_STATES if any(s.topic == JOINT_STATES for s in sources) else sources[0].topic
    return Interface(sources, sink, trigger=trigger, rate_hz=0.0, max_age=0.0)


def _sources(part: ObservationPart) -> list[Source]:
    if part.source in JOINT_FIELDS:
        return [Source(JOINT_STATES, JOINT_STATE, joints=part.names, field=JOINT_FIELDS[part.source])]
    return [Source(sensor_topic(name), FLOAT64_ARRAY, indices=tuple(range(len(addresses))))
            for name, addresses in part.by_name().items()]
