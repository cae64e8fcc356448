"""Message classes by their ROS type names ('sensor_msgs/msg/JointState'), and the float
fields inside them (no node needed)."""

from __future__ import annotations

import importlib

from ddpg_ros.errors import UserInputError


class MessageTypeError(UserInputError):
    """A message type name, or a field path in one, that names nothing usable."""


def import_message(type_name: str):
    """'pkg/msg/Type' -> the rclpy message class; MessageTypeError for a name that is not one."""
    parts = type_name.split("/")
    if len(parts) != 3 or parts[1] != "msg" or not all(parts):
        raise MessageTypeError(f"not a message type (pkg/msg/Type): {type_name!r}")
    try:
        return getattr(importlib.import_module(f"{parts[0]}.msg"), parts[2])
    except (ImportError, AttributeError) as exc:
        raise MessageTypeError(f"unknown message type {type_name!r} ({exc})") from exc


def float_paths(msg_class, path: str) -> list[str]:
    """The dotted paths of the float values at `path` in `msg_class`: itself for a float, each
    float of a sub-message in its declared order (a Vector3 gives x, y, z; a Quaternion x, y, z, w).
    MessageTypeError names the fields there are where `path` names none."""
    node = msg_class()
    for part in path.split("."):
        fields = node.get_fields_and_field_types() if hasattr(node, "get_fields_and_field_types") else {}
        if part not in fields:
            raise MessageTypeError(f"{type(node).__name__} has no field {part!r} "
                                   f"(it has: {', '.join(fields) or 'none'})")
        node = getattr(node, part)
    if isinstance(node, float):
        return [path]
    if not hasattr(node, "get_fields_and_field_types"):
        raise MessageTypeError(f"{msg_class.__name__}.{path} is not a float or a message of floats")
    paths = [f"{path}.{name}" for name, kind in node.get_fields_and_field_types().items() if kind == "double"]
    if not paths:
        raise MessageTypeError(f"{msg_class.__name__}.{path} holds no float fields")
    return paths
