"""The interface file: which standard topics make the actor's input, and where its action goes.

    observation:                 # concatenated in this order: the actor's input vector
      - {topic: /joint_states, type: sensor_msgs/msg/JointState, joints: [slider, hinge], field: position}
      - {topic: /imu, type: sensor_msgs/msg/Imu, field: angular_velocity}
      - {topic: /odom, type: nav_msgs/msg/Odometry, fields: [twist.twist.linear.x, twist.twist.angular.z]}
      - {topic: /features, type: std_msgs/msg/Float64MultiArray, indices: [0, 2]}
    action:
      topic: /forward_command_controller/commands
      type: std_msgs/msg/Float64MultiArray   # or trajectory_msgs/msg/JointTrajectory, geometry_msgs/msg/Twist
      joints: [slider]      # JointTrajectory joint_names; documents the order otherwise
      field: positions      # JointTrajectory: positions | velocities | effort
      fields: [linear.x, angular.z]          # Twist: one field per action value
      low: [-3.0]           # env units; default: the local action bounds (the checkpoint file's, or the env's made here)
      high: [3.0]
    trigger: /joint_states  # act once per message of this topic (default: the first input's)
    rate_hz: 100            # or act on a timer with the latest inputs
    max_age: 0.1            # s; a tick whose inputs arrived longer ago is not acted on

Everything is checked here, at start-up, against the message classes (no node needed):
a bad file is an InterfaceError naming the key and the reason.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import yaml

from ddpg_ros.errors import UserInputError
from ddpg_ros.user_files import UserFileError, read_yaml_file
from ddpg_ros.interface.message_types import float_paths, import_message

JOINT_STATE = "sensor_msgs/msg/JointState"
MULTI_ARRAYS = ("std_msgs/msg/Float64MultiArray", "std_msgs/msg/Float32MultiArray")
FLOAT64_ARRAY = "std_msgs/msg/Float64MultiArray"
JOINT_TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
TWIST = "geometry_msgs/msg/Twist"
JOINT_STATE_FIELDS = ("position", "velocity", "effort")
TRAJECTORY_FIELDS = {"position": "positions", "positions": "positions", "velocity": "velocities",
                     "velocities": "velocities", "effort": "effort", "efforts": "effort"}
SINK_TYPES = (FLOAT64_ARRAY, JOINT_TRAJECTORY, TWIST)


class InterfaceError(UserInputError):
    pass


@dataclass(frozen=True)
class Source:
    """One part of the observation: `size` floats taken from each message on `topic`."""
    topic: str
    type_name: str
    joints: tuple[str, ...] = ()   # JointState: picked by name
    field: str = ""                # JointState: position | velocity | effort
    indices: tuple[int, ...] = ()  # Float64/32MultiArray
    paths: tuple[str, ...] = ()    # any other message: dotted paths of floats
    clip: tuple[float, float] | None = None  # applied to the values (gymnasium clips Hopper's velocities)

    @property
    def size(self) -> int:
        return len(self.joints or self.indices or self.paths)


@dataclass(frozen=True)
class Sink:
    topic: str
    type_name: str
    joints: tuple[str, ...] = ()
    field: str = "positions"       # JointTrajectory's point field
    paths: tuple[str, ...] = ()    # Twist
    low: tuple[float, ...] | None = None
    high: tuple[float, ...] | None = None


@dataclass(frozen=True)
class Interface:
    observation: tuple[Source, ...]
    action: Sink
    trigger: str | None       # None: on a timer at rate_hz
    rate_hz: float
    max_age: float

    @property
    def obs_dim(self) -> int:
        return sum(s.size for s in self.observation)

    @property
    def topics(self) -> list[tuple[str, str]]:
        """(topic, type) of each input, once each, in order."""
        return list(dict.fromkeys((s.topic, s.type_name) for s in self.observation))


def load_interface(path: str | Path) -> Interface:
    try:
        data = read_yaml_file(path, "interface")
    except UserFileError as exc:
        raise InterfaceError(str(exc)) from None
    try:
        return parse_interface(data)
    except InterfaceError as exc:
        raise InterfaceError(f"interface {path}: {exc}") from exc


def parse_interface(data) -> Interface:
    if not isinstance(data, dict):
        raise InterfaceError("must be a mapping with 'observation' and 'action'")
    _no_unknown_keys("the file", data, {"observation", "action", "trigger", "rate_hz", "max_age"})
    observation = data.get("observation")
    if not isinstance(observation, list) or not observation:
        raise InterfaceError("'observation' must be a non-empty list of sources")
    sources = tuple(_source(i, s) for i, s in enumerate(observation))
    sink = _sink(data.get("action"))
    rate_hz = _number(data, "rate_hz", 0.0, "the file")
    trigger = data.get("trigger")
    if trigger is not None and rate_hz > 0:
        raise InterfaceError("give either 'trigger' or 'rate_hz', not both")
    if trigger is None and rate_hz <= 0:
        trigger = sources[0].topic
    if trigger is not None and trigger not in {s.topic for s in sources}:
        raise InterfaceError(f"trigger {trigger!r} is none of the observation topics")
    max_age = _number(data, "max_age", 0.0, "the file")
    if rate_hz < 0 or max_age < 0:
        raise InterfaceError("'rate_hz' and 'max_age' must not be negative")
    return Interface(sources, sink, trigger, rate_hz, max_age)


def _source(i: int, entry) -> Source:
    where = f"observation[{i}]"
    if not isinstance(entry, dict):
        raise InterfaceError(f"{where} must be a mapping with topic and type")
    _no_unknown_keys(where, entry, {"topic", "type", "joints", "field", "fields", "indices", "clip"})
    topic, type_name = _topic_and_type(where, entry)
    clip = _clip(where, entry.get("clip"))
    if type_name == JOINT_STATE:
        joints = _names(where, entry, "joints", required=True)
        field = entry.get("field", "position")
        if field not in JOINT_STATE_FIELDS:
            raise InterfaceError(f"{where}: field {field!r} of a JointState must be one of {JOINT_STATE_FIELDS}")
        return Source(topic, type_name, joints=joints, field=field, clip=clip)
    if type_name in MULTI_ARRAYS:
        indices = entry.get("indices")
        if (not isinstance(indices, list) or not indices
                or not all(isinstance(k, int) and not isinstance(k, bool) and k >= 0 for k in indices)):
            raise InterfaceError(f"{where}: a {type_name} source needs 'indices', a list of indices >= 0")
        return Source(topic, type_name, indices=tuple(indices), clip=clip)
    return Source(topic, type_name, paths=_float_paths(where, type_name, entry), clip=clip)


def _sink(entry) -> Sink:
    where = "action"
    if not isinstance(entry, dict):
        raise InterfaceError("'action' must be a mapping with topic and type")
    _no_unknown_keys(where, entry, {"topic", "type", "joints", "field", "fields", "low", "high"})
    topic, type_name = _topic_and_type(where, entry)
    if type_name not in SINK_TYPES:
        raise InterfaceError(f"action type {type_name!r} is not one of {', '.join(SINK_TYPES)}")
    joints = _names(where, entry, "joints", required=type_name == JOINT_TRAJECTORY)
    field = entry.get("field", "positions")
    if type_name == JOINT_TRAJECTORY and field not in TRAJECTORY_FIELDS:
        raise InterfaceError(f"action field {field!r} must be one of positions, velocities, effort")
    paths = _float_paths(where, type_name, entry) if type_name == TWIST else ()
    low, high = _bound(entry, "low"), _bound(entry, "high")
    if (low is None) != (high is None):
        raise InterfaceError("action: give both 'low' and 'high', or neither")
    if low is not None and (len(low) != len(high) or any(lo >= hi for lo, hi in zip(low, high))):
        raise InterfaceError(f"action: low {list(low)} and high {list(high)} must have one value per action, "
                             "each low below its high")
    return Sink(topic, type_name, joints, TRAJECTORY_FIELDS.get(field, "positions"), paths, low, high)


def check_against_actor(interface: Interface, obs_dim: int, act_dim: int) -> None:
    """InterfaceError unless the file's sizes are the actor's."""
    if interface.obs_dim != obs_dim:
        parts = " + ".join(f"{s.size} ({s.topic})" for s in interface.observation)
        raise InterfaceError(f"the observation composed from the interface has {parts} = {interface.obs_dim} "
                             f"values; the actor expects {obs_dim}")
    sink = interface.action
    sizes = {"joints": len(sink.joints), "fields": len(sink.paths), "low": len(sink.low or ())}
    for key, size in sizes.items():
        if size and size != act_dim:
            raise InterfaceError(f"action {key} lists {size} values; the actor gives {act_dim}")


def _topic_and_type(where: str, entry: dict) -> tuple[str, str]:
    topic, type_name = entry.get("topic"), entry.get("type")
    if not isinstance(topic, str) or not topic:
        raise InterfaceError(f"{where}: 'topic' must be a topic name")
    if not isinstance(type_name, str):
        raise InterfaceError(f"{where}: 'type' must be a message type such as {JOINT_STATE}")
    try:
        import_message(type_name)
    except ValueError as exc:
        raise InterfaceError(f"{where}: {exc}") from exc
    return topic, type_name


def _float_paths(where: str, type_name: str, entry: dict) -> tuple[str, ...]:
    if ("field" in entry) == ("fields" in entry):
        raise InterfaceError(f"{where}: a {type_name} needs 'field' (a sub-message such as angular_velocity) "
                             "or 'fields' (dotted paths such as linear.x), one of the two")
    wanted = [entry["field"]] if "field" in entry else entry["fields"]
    if not isinstance(wanted, list) or not wanted or not all(isinstance(p, str) for p in wanted):
        raise InterfaceError(f"{where}: 'fields' must be a list of dotted field names")
    msg_class = import_message(type_name)
    try:
        return tuple(p for path in wanted for p in float_paths(msg_class, path))
    except ValueError as exc:
        raise InterfaceError(f"{where}: {exc}") from exc


def _names(where: str, entry: dict, key: str, required: bool) -> tuple[str, ...]:
    names = entry.get(key)
    if names is None and not required:
        return ()
    if not isinstance(names, list) or not names or not all(isinstance(n, str) and n for n in names):
        raise InterfaceError(f"{where}: '{key}' must be a non-empty list of names")
    if len(set(names)) != len(names):
        raise InterfaceError(f"{where}: '{key}' names a joint twice: {names}")
    return tuple(names)


def _number(data: dict, key: str, default: float, where: str) -> float:
    value = data.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InterfaceError(f"{where}: '{key}' must be a number, not {value!r}")
    return float(value)


def _bound(entry: dict, key: str) -> tuple[float, ...] | None:
    value = entry.get(key)
    if value is None:
        return None
    if not isinstance(value, list) or not value or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        raise InterfaceError(f"action: '{key}' must be a list of numbers")
    return tuple(float(v) for v in value)


def _clip(where: str, value) -> tuple[float, float] | None:
    if value is None:
        return None
    if (not isinstance(value, list) or len(value) != 2
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value) or value[0] >= value[1]):
        raise InterfaceError(f"{where}: 'clip' must be [low, high] with low < high")
    return float(value[0]), float(value[1])


def _no_unknown_keys(where: str, entry: dict, known: set) -> None:
    unknown = sorted(set(entry) - known)
    if unknown:
        raise InterfaceError(f"{where}: unknown key(s) {unknown} (known: {sorted(known)})")


def dump_interface(interface: Interface) -> str:
    """The YAML text of `interface` (what `trainer interface` writes)."""
    def source(s: Source) -> dict:
        entry = {"topic": s.topic, "type": s.type_name}
        if s.joints:
            entry.update(joints=list(s.joints), field=s.field)
        elif s.indices:
            entry["indices"] = list(s.indices)
        else:
            entry["fields"] = list(s.paths)
        if s.clip:
            entry["clip"] = list(s.clip)
        return entry

    sink = interface.action
    action = {"topic": sink.topic, "type": sink.type_name}
    if sink.joints:
        action["joints"] = list(sink.joints)
    if sink.type_name == JOINT_TRAJECTORY:
        action["field"] = sink.field
    if sink.paths:
        action["fields"] = list(sink.paths)
    if sink.low is not None:
        action.update(low=list(sink.low), high=list(sink.high))
    data = {"observation": [source(s) for s in interface.observation], "action": action}
    data.update({"trigger": interface.trigger} if interface.trigger else {"rate_hz": interface.rate_hz})
    if interface.max_age:
        data["max_age"] = interface.max_age
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=120)
