"""ROS 2 .msg definitions: finding them, concatenating them as rosbag2 does, parsing them back.

rosbag2 stores each channel's schema as the `ros2msg` "complete message definition": the
type's own .msg text first, then every dependency once, depth first, each preceded by a line
of 80 '=' and a `MSG: pkg/Type` line (rosbag2_cpp's LocalMessageDefinitionSource). We write
that form and read it back (also the variants other writers emit: `MSG: pkg/msg/Type`,
comments stripped, dependencies in any order).

No rclpy: the .msg files are looked up under the ament prefixes (AMENT_PREFIX_PATH, then
sys.prefix, where the ROS wheels install share/<pkg>/msg/), then this repository's
msgs_schema/ddpg_ros_msgs/ for our own package, then a small embedded copy of std_msgs/Header and
builtin_interfaces/Time so the trainer works where no ROS is installed.
"""

from __future__ import annotations

import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

OUR_PACKAGE = "ddpg_ros_msgs"
OBSERVATION_TYPE = "ddpg_ros_msgs/msg/Observation"
ACTION_TYPE = "ddpg_ros_msgs/msg/Action"

DELIMITER = "=" * 80 + "\n"

PRIMITIVE_TYPES = frozenset(
    {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
     "int32", "uint32", "int64", "uint64", "string", "wstring"}
)

# Copies of the two standard definitions our messages depend on, byte for byte as the Jazzy
# wheels install them, so schemas written without ROS match those written with it.
_EMBEDDED_MSG_TEXT = {
    "builtin_interfaces/msg/Time": (
        "# This message communicates ROS Time defined here:\n"
        "# https://design.ros2.org/articles/clock_and_time.html\n"
        "\n"
        "# The seconds component, valid over all int32 values.\n"
        "int32 sec\n"
        "\n"
        "# The nanoseconds component, valid in the range [0, 1e9), to be added to the seconds component. \n"
        "# e.g.\n"
        "# The time -1.7 seconds is represented as {sec: -2, nanosec: 3e8}\n"
        "# The time 1.7 seconds is represented as {sec: 1, nanosec: 7e8}\n"
        "uint32 nanosec\n"
    ),
    "std_msgs/msg/Header": (
        "# Standard metadata for higher-level stamped data types.\n"
        "# This is generally used to communicate timestamped data\n"
        "# in a particular coordinate frame.\n"
        "\n"
        "# Two-integer timestamp that is expressed as seconds and nanoseconds.\n"
        "builtin_interfaces/Time stamp\n"
        "\n"
        "# Transform frame with which this data is associated.\n"
        "string frame_id\n"
    ),
}

_REPO_MSGS_DIR = Path(__file__).resolve().parents[2] / "msgs_schema" / "ddpg_ros_msgs" / "msg"


class MsgDefError(ValueError):
    """A type name that cannot be understood or a definition that cannot be found or parsed."""


def normalize_type_name(name: str, package_context: str = "") -> str:
    """'std_msgs/Header', 'std_msgs/msg/Header' or bare 'Header' (in a package) -> 'std_msgs/msg/Header'."""
    parts = name.strip().split("/")
    if len(parts) == 1 and package_context:
        return f"{package_context}/msg/{parts[0]}"
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    if len(parts) == 3:
        return name.strip()
    raise MsgDefError(f"type name not understood: {name!r}")


def _ament_prefixes() -> list[Path]:
    prefixes = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(Path(sys.prefix))
    return prefixes


def find_msg_text(type_name: str) -> str:
    """The .msg text of `pkg/msg/Type` from the ament prefixes, this repo or the embedded copies."""
    package, namespace, base = normalize_type_name(type_name).split("/")
    for prefix in _ament_prefixes():
        candidate = prefix / "share" / package / namespace / f"{base}.msg"
        if candidate.is_file():
            return candidate.read_text()
    if package == OUR_PACKAGE and (_REPO_MSGS_DIR / f"{base}.msg").is_file():
        return (_REPO_MSGS_DIR / f"{base}.msg").read_text()
    embedded = _EMBEDDED_MSG_TEXT.get(f"{package}/{namespace}/{base}")
    if embedded is not None:
        return embedded
    raise MsgDefError(
        f"no .msg definition for {type_name}: looked under share/{package}/{namespace}/ of "
        f"{[str(p) for p in _ament_prefixes()]}"
    )


def rosbags_typestore():
    """A rosbags Jazzy typestore that knows our two messages, for reading or writing our bags
    with rosbags (an optional dependency: `pip install rosbags`)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for type_name in (OBSERVATION_TYPE, ACTION_TYPE):
        types.update(get_types_from_msg(find_msg_text(type_name), type_name))
    store.register(types)
    return store


# Field types as rosbag2 finds them ("foo_msgs/Bar" in "foo_msgs/Bar[] bar"), at a line start.
_MSG_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")


def _rosbag2_dependencies(text: str, package: str) -> list[str]:
    """Dependency names exactly as rosbag2 spells them in `MSG:` lines, in its (sorted) order."""
    deps = set()
    for match in _MSG_FIELD_TYPE.finditer(text):
        type_name = match.group(1)
        base = type_name.split("<=")[0]
        if base in PRIMITIVE_TYPES:
            continue
        deps.add(type_name if "/" in type_name else f"{package}/{type_name}")
    return sorted(deps)


def full_definition_text(type_name: str) -> str:
    """The `ros2msg` schema text of a type with all its dependencies, as rosbag2 writes it."""
    seen: set[str] = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise MsgDefError(f"too deep resolving the definition of {type_name}")
        package = normalize_type_name(name).split("/")[0]
        text = find_msg_text(name)
        result = text
        for dep in _rosbag2_dependencies(text, package):
            key = normalize_type_name(dep)
            if key not in seen:
                seen.add(key)
                result += "\n" + DELIMITER + f"MSG: {dep}\n" + append(dep, depth - 1)
        return result

    return append(normalize_type_name(type_name), 50)


# ---------------------------------------------------------------------------------------------
# Parsing definitions back (from bag schemas)


@dataclass(frozen=True)
class Field:
    name: str
    type_name: str  # a primitive name or a normalised 'pkg/msg/Type'
    is_array: bool = False
    array_length: int | None = None  # fixed length T[N]; None with is_array: a sequence T[] / T[<=N]

    @property
    def is_primitive(self) -> bool:
        return self.type_name in PRIMITIVE_TYPES


@dataclass
class MessageDefinition:
    type_name: str
    fields: list[Field] = field(default_factory=list)


_FIELD_LINE = re.compile(
    r"^(?P<type>[a-zA-Z0-9_/]+)(?P<bound><=\d+)?(?P<array>\[(?P<alen><=)?(?P<n>\d*)\])?\s+(?P<name>[a-zA-Z_]\w*)(?P<rest>.*)$"
)


def parse_msg(text: str, type_name: str) -> MessageDefinition:
    """One .msg text (no delimiters) -> its fields; constants and comments are skipped."""
    package = type_name.split("/")[0]
    definition = MessageDefinition(type_name)
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        match = _FIELD_LINE.match(line)
        if match is None:
            raise MsgDefError(f"{type_name}: cannot parse line {raw!r}")
        rest = match.group("rest").lstrip()
        if rest.startswith("="):  # a constant (`uint8 FOO=1`), not part of the wire format
            continue
        base = match.group("type")
        resolved = base if base in PRIMITIVE_TYPES else normalize_type_name(base, package)
        if base == "Header" and package != "std_msgs":  # ROS 1 heritage some writers keep
            resolved = "std_msgs/msg/Header"
        is_array = match.group("array") is not None
        fixed = int(match.group("n")) if is_array and match.group("n") and not match.group("alen") else None
        definition.fields.append(Field(match.group("name"), resolved, is_array, fixed))
    return definition


def parse_full_definition(text: str, type_name: str) -> dict[str, MessageDefinition]:
    """A `ros2msg` complete definition -> {normalised type name: definition} for it and its dependencies."""
    root = normalize_type_name(type_name)
    sections = re.split(r"(?:^|\n)=+\n", text)
    definitions: dict[str, MessageDefinition] = {root: parse_msg(sections[0], root)}
    for section in sections[1:]:
        header, _, body = section.partition("\n")
        if not header.startswith("MSG:"):
            raise MsgDefError(f"{type_name}: unsupported schema section {header!r} (only MSG: sections)")
        name = normalize_type_name(header[4:].strip())
        definitions[name] = parse_msg(body, name)
    return definitions


def resolve_definitions(text: str | None, type_name: str) -> dict[str, MessageDefinition]:
    """Definitions from an embedded schema text, completed from local .msg files where it lacks some."""
    definitions = parse_full_definition(text, type_name) if text else {}
    pending = [normalize_type_name(type_name)]
    while pending:
        name = pending.pop()
        if name not in definitions:
            definitions[name] = parse_msg(find_msg_text(name), name)
        pending.extend(f.type_name for f in definitions[name].fields
                       if not f.is_primitive and f.type_name not in definitions)
    return definitions
