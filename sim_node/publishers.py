"""sim_node's loop topics: the LoopOutput (sim_node/loop.py) that turns each observation record
into an Observation, joint_states and /clock, and publishes them."""

from __future__ import annotations

import array

import numpy as np
from ddpg_ros_msgs.msg import Observation
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from ddpg_ros.ros import loop_qos, names
from ddpg_ros.ros.stamps import time_msg
from sim_node.loop import ObservationRecord


class LoopPublishers:
    def __init__(self, node, params, joints):
        """`joints`: the env's MujocoJoints, or None where no joint_states are published."""
        self.node = node
        self.params = params  # SimParameters; only start-up ones are read here
        self.joints = joints
        self.ros2_control = params.interface == "ros2_control"
        self.observation = node.create_publisher(Observation, names.OBSERVATION, loop_qos.STREAM_PUBLISHER)
        self.joint_states = (node.create_publisher(JointState, names.JOINT_STATES, loop_qos.STREAM_PUBLISHER)
                             if joints else None)
        self.clock = node.create_publisher(Clock, names.CLOCK, 10) if params.publish_clock else None
        self.joint_states_stamp = None  # stamp of the joint_states due in slack time (None: none due)

    @property
    def state(self):
        """The publisher of what the policy acts on."""
        return self.joint_states if self.ros2_control else self.observation

    def stamp_ns(self, sim_time_ns: int) -> int:
        if self.clock is not None:
            self.clock.publish(Clock(clock=time_msg(sim_time_ns)))
            return sim_time_ns
        return self.node.get_clock().now().nanoseconds

    def compose(self, record: ObservationRecord) -> Observation:
        msg = Observation()
        msg.header.stamp = time_msg(record.stamp_ns)
        msg.header.frame_id = self.params.env_id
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
        js = JointState(name=self.joints.names, position=self.joints.positions(),
                        velocity=self.joints.velocities())
        js.header.stamp = stamp
        self.joint_states_stamp = None
        self.joint_states.publish(js)
