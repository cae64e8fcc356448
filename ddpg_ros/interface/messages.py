"""The actor's input from standard messages, and its action as a standard message (no node;
policy_node acts with them, `trainer bags --interface` reads logs with them).

`Composer` keeps the newest message of each input topic with the time it arrived and
builds the observation vector from them; what cannot be used raises `Rejected` with the
reason counted on /diagnostics and a line that says what was wrong. `CommandBuilder`
makes the command message for an action in env units.
"""

from __future__ import annotations

import math
from operator import attrgetter

import numpy as np
from builtin_interfaces.msg import Duration

from ddpg_ros.interface.message_types import import_message
from ddpg_ros.interface.file import FLOAT64_ARRAY, JOINT_STATE, JOINT_TRAJECTORY, MULTI_ARRAYS, Interface, Sink, Source

# Why an input is not acted on (policy_node) or makes no transition (trainer bags --interface),
# as counted per reason and shown on /diagnostics.
WRONG_SIZE = "wrong_size"
NON_FINITE = "non_finite"
TOO_OLD = "too_old"
TERMINAL = "terminal"            # nothing to act on: the sim resets next (not an error)
MISSING_JOINT = "missing_joint"  # a joint the interface names is not in the JointState
NO_INPUT_YET = "no_input_yet"    # an input topic has sent nothing yet



class Rejected(Exception):
    def __init__(self, reason: str, text: str):
        super().__init__(text)
        self.reason = reason


class _ByName:
    """Values of named joints from a message's names and values, whatever order it lists them in
    (JointState's name/position, JointTrajectory's joint_names/points[0])."""

    def __init__(self, joints: tuple[str, ...], topic: str, type_label: str):
        self.joints, self.topic, self.type_label = joints, topic, type_label
        self._names: tuple = ()
        self._index: list[int] = []

    def pick(self, names, values, field: str) -> list[float]:
        names = tuple(names)
        if names != self._names:  # a robot's joint order rarely changes: look it up once
            position = {name: i for i, name in enumerate(names)}
            missing = [j for j in self.joints if j not in position]
            if missing:
                raise Rejected(MISSING_JOINT, f"{self.topic}: joint(s) {missing} missing from the "
                                              f"{self.type_label} (it names {list(names)})")
            self._names, self._index = names, [position[j] for j in self.joints]
        if len(values) != len(names):
            raise Rejected(WRONG_SIZE, f"{self.topic}: {self.type_label} has {len(names)} names but "
                                       f"{len(values)} {field} values")
        return [values[i] for i in self._index]


def _joint_picker(source: Source):
    by_name = _ByName(source.joints, source.topic, "JointState")
    return lambda msg: by_name.pick(msg.name, getattr(msg, source.field), source.field)


def _index_picker(source: Source):
    def pick(msg) -> list[float]:
        data = msg.data
        if max(source.indices) >= len(data):
            raise Rejected(WRONG_SIZE, f"{source.topic}: {len(data)} values, index {max(source.indices)} wanted")
        return [data[i] for i in source.indices]
    return pick


def _path_picker(source: Source):
    getters = [attrgetter(p) for p in source.paths]
    return lambda msg: [g(msg) for g in getters]


def picker(source: Source):
    if source.type_name == JOINT_STATE:
        return _joint_picker(source)
    if source.type_name in MULTI_ARRAYS:
        return _index_picker(source)
    return _path_picker(source)


class Composer:
    """The newest message per input topic, and the observation vector made from them."""

    def __init__(self, interface: Interface):
        self.interface = interface
        self.latest: dict[str, tuple[object, float]] = {}  # topic -> (message, monotonic arrival)
        self.parts = [(s, picker(s)) for s in interface.observation]
        self.buffer = np.zeros(interface.obs_dim, dtype=np.float32)

    def receive(self, topic: str, msg, now: float) -> None:
        self.latest[topic] = (msg, now)

    def compose(self, now: float) -> np.ndarray:
        """The observation from the newest inputs, or Rejected."""
        max_age = self.interface.max_age
        at = 0
        for source, pick in self.parts:
            entry = self.latest.get(source.topic)
            if entry is None:
                raise Rejected(NO_INPUT_YET, f"no message on {source.topic} yet")
            msg, arrived = entry
            if max_age > 0 and now - arrived > max_age:
                raise Rejected(TOO_OLD, f"{source.topic}: newest message arrived {now - arrived:.3f} s ago "
                                        f"(max_age {max_age} s): not acted on")
            values = pick(msg)
            if source.clip:
                values = np.clip(values, *source.clip)
            self.buffer[at:at + source.size] = values
            at += source.size
        if not np.all(np.isfinite(self.buffer)):
            bad = [i for i, v in enumerate(self.buffer) if not math.isfinite(v)]
            raise Rejected(NON_FINITE, f"observation values {bad} are NaN/inf: not acted on")
        return self.buffer


class CommandBuilder:
    """The command message for an action in env units."""

    def __init__(self, sink: Sink):
        self.sink = sink
        self.msg_class = import_message(sink.type_name)

    def build(self, action: np.ndarray, stamp=None, period_s: float = 0.0):
        """`stamp`: of the input answered (JointTrajectory's header); `period_s`: the control
        period, JointTrajectory's time_from_start."""
        values = [float(v) for v in action]
        if self.sink.type_name == FLOAT64_ARRAY:
            return self.msg_class(data=values)
        if self.sink.type_name == JOINT_TRAJECTORY:
            return self._trajectory(values, stamp, period_s)
        return self._named(values)

    def _trajectory(self, values: list[float], stamp, period_s: float):
        from trajectory_msgs.msg import JointTrajectoryPoint

        ns = max(0, int(round(period_s * 1e9)))
        point = JointTrajectoryPoint(time_from_start=Duration(sec=ns // 10**9, nanosec=ns % 10**9))
        setattr(point, self.sink.field, values)
        msg = self.msg_class(joint_names=list(self.sink.joints), points=[point])
        if stamp is not None:
            msg.header.stamp = stamp
        return msg

    def _named(self, values: list[float]):
        msg = self.msg_class()
        for path, value in zip(self.sink.paths, values):
            *parents, leaf = path.split(".")
            setattr(attrgetter(".".join(parents))(msg) if parents else msg, leaf, value)
        return msg


class CommandReader:
    """The action in env units from a recorded command message (the inverse of CommandBuilder),
    or Rejected: a JointTrajectory's joints are picked by name, whatever order it lists them in."""

    def __init__(self, sink: Sink, act_dim: int):
        self.sink, self.act_dim = sink, act_dim
        self._getters = [attrgetter(p) for p in sink.paths]
        self._by_name = _ByName(sink.joints, sink.topic, "JointTrajectory")

    def read(self, msg) -> np.ndarray:
        if self.sink.type_name == FLOAT64_ARRAY:
            values = list(msg.data)
        elif self.sink.type_name == JOINT_TRAJECTORY:
            values = self._trajectory(msg)
        else:
            values = [g(msg) for g in self._getters]
        action = np.asarray(values, dtype=np.float64)
        if action.shape != (self.act_dim,):
            raise Rejected(WRONG_SIZE, f"{self.sink.topic}: {len(values)} values, the actor has {self.act_dim}")
        if not np.all(np.isfinite(action)):
            raise Rejected(NON_FINITE, f"{self.sink.topic}: command with NaN/inf")
        return action

    def _trajectory(self, msg) -> list[float]:
        if not msg.points:
            raise Rejected(WRONG_SIZE, f"{self.sink.topic}: JointTrajectory without points")
        values = getattr(msg.points[0], self.sink.field)
        if not self.sink.joints:
            return list(values)
        return self._by_name.pick(msg.joint_names, values, self.sink.field)
