"""sim_node's loop topics: the LoopOutput (sim_node/loop.py) that turns each observation record
into an Observation, joint_states (with a task's sensors/<name> just before it) and /clock, and
publishes them."""

from __future__ import annotations

import array

import numpy as np
from ddpg_ros_msgs.msg import Observation
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from ddpg_ros.envs import task_env_of
from ddpg_ros.ros import loop_qos, names
from ddpg_ros.ros.stamps import time_msg
from ddpg_ros.interface.for_task import interface_for_task, sensor_topic
from sim_node.loop import ObservationRecord


class SensorPublishers:
    """sensors/<name>: one std_msgs/Float64MultiArray per MJCF sensor a task's observation reads,
    with all of its values, as the task's interface file (ddpg_ros.interface.for_task) reads them."""

    def __init__(self, node, data, addresses: dict[str, np.ndarray], trigger: str):
        """`addresses`: the sensordata addresses to publish on each topic; `trigger`: the topic the
        policy acts on, published after the others (joint_states, or a sensors-only task's first sensor)."""
        self.data = data  # the env's MjData: after a step or reset, its sensordata is the new state's
        self.outputs = []
        self.trigger = None  # the trigger's publisher, where it is a sensor's
        for topic in sorted(addresses, key=lambda each: each == trigger):  # stable: the trigger last
            publisher = node.create_publisher(Float64MultiArray, topic, loop_qos.STREAM_PUBLISHER)
            self.outputs.append((publisher, addresses[topic]))
            self.trigger = publisher if topic == trigger else self.trigger

    @classmethod
    def of_env(cls, node, env) -> "SensorPublishers | None":
        """The sensors of a task file's env (ddpg_ros.task.env.TaskEnv); None for any other env."""
        base = task_env_of(env)
        if base is None:
            return None
        addresses = {sensor_topic(name): at for part in base.layout.observation if part.source == "sensordata"
                     for name, at in part.by_name().items()}
        return cls(node, base.data, addresses, interface_for_task(env).trigger)

    def publish(self) -> None:
        for publisher, addresses in self.outputs:
            publisher.publish(Float64MultiArray(data=self.data.sensordata[addresses].tolist()))


class LoopPublishers:
    def __init__(self, node, params, env_id: str, joints, sensors: SensorPublishers | None = None):
        """`env_id`: what each Observation's frame_id says (a task file's absolute path, so that a
        bag recorded from it trains from any folder); `joints`: the env's MujocoJoints, or None where
        no joint_states are published; `sensors`: a task's, published with each joint_states."""
        self.node = node
        self.env_id = env_id
        self.params = params  # SimParameters; only start-up ones are read here
        self.joints = joints
        self.sensors = sensors
        self.ros2_control = params.interface == "ros2_control"
        self.observation = node.create_publisher(Observation, names.OBSERVATION, loop_qos.STREAM_PUBLISHER)
        self.joint_states = (node.create_publisher(JointState, names.JOINT_STATES, loop_qos.STREAM_PUBLISHER)
                             if joints else None)
        self.clock = node.create_publisher(Clock, names.CLOCK, 10) if params.publish_clock else None
        self.joint_states_stamp = None  # stamp of the joint_states due in slack time (None: none due)

    @property
    def state(self):
        """The publisher of what the policy acts on (the interface file's trigger)."""
        if not self.ros2_control:
            return self.observation
        return self.sensors.trigger if self.sensors and self.sensors.trigger else self.joint_states

    def stamp_ns(self, sim_time_ns: int) -> int:
        if self.clock is not None:
            self.clock.publish(Clock(clock=time_msg(sim_time_ns)))
            return sim_time_ns
        return self.node.get_clock().now().nanoseconds

    def compose(self, record: ObservationRecord) -> Observation:
        msg = Observation()
        msg.header.stamp = time_msg(record.stamp_ns)
        msg.header.frame_id = self.env_id
        msg.episode = record.episode
        msg.step = record.step
        msg.observation = array.array("f", np.asarray(record.observation, dtype=np.float32).tobytes())
        msg.reward = record.reward
        msg.terminated = record.terminated
        msg.truncated = record.truncated
        msg.fallback_action = record.fallback_action
        return msg

    def publish(self, msg: Observation) -> None:
        stamp = msg.header.stamp
        if self.ros2_control and not (msg.terminated or msg.truncated):
            # The policy acts on joint_states: at once. A terminal state is not published there: a
            # command has no stamp to say what it answers, and an answer to the terminal state
            # would be applied to the reset one (Observation still carries the terminal state).
            self._publish_joints(stamp)
        self.observation.publish(msg)
        # Otherwise joint_states (for tools, not for the policy) waits for slack time: the physics
        # does not move before the next tick, which publishes it first if slack never came.
        self.joint_states_stamp = stamp if self.joint_states is not None and not self.ros2_control else None

    def before_step(self) -> None:
        self.flush_joint_states()

    def flush_joint_states(self) -> bool:
        """Publish the joint_states that is due, if one is; True when one went out."""
        if self.joint_states_stamp is None:
            return False
        self._publish_joints(self.joint_states_stamp)
        return True

    def _publish_joints(self, stamp) -> None:
        if self.sensors is not None:
            # Before joint_states, a sensors-only task's trigger last among them: the policy acts on its
            # trigger with the newest message of each other input.
            self.sensors.publish()
        js = JointState(name=self.joints.names, position=self.joints.positions(),
                        velocity=self.joints.velocities())
        js.header.stamp = stamp
        self.joint_states_stamp = None
        self.joint_states.publish(js)
