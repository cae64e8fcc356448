"""Offered QoS profiles in the YAML form rosbag2 (metadata version 9, Jazzy) writes them.

The same list appears twice in a bag: under each topic in metadata.yaml and, as a YAML
string, in the MCAP channel's `offered_qos_profiles` metadata entry. `ros2 bag play` uses it
to publish with the recorded durability and reliability, so we keep what the publishers
offered (the recorder reads it from rclpy's get_publishers_info_by_topic).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import yaml

# rosbag2 writes rmw's "infinite" duration this way (RMW_DURATION_INFINITE split in sec/nsec).
INFINITE_SEC = 9223372036
INFINITE_NSEC = 854775807


@dataclass(frozen=True)
class QosDuration:
    sec: int = INFINITE_SEC
    nsec: int = INFINITE_NSEC


@dataclass(frozen=True)
class QosProfile:
    history: str = "keep_last"  # keep_last | keep_all | system_default | unknown
    depth: int = 10
    reliability: str = "reliable"  # reliable | best_effort | system_default | unknown
    durability: str = "volatile"  # volatile | transient_local | system_default | unknown
    deadline: QosDuration = QosDuration()
    lifespan: QosDuration = QosDuration()
    liveliness: str = "automatic"  # automatic | manual_by_topic | system_default | unknown
    liveliness_lease_duration: QosDuration = QosDuration()
    avoid_ros_namespace_conventions: bool = False

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "QosProfile":
        def duration(value: Any) -> QosDuration:
            if isinstance(value, dict):
                return QosDuration(int(value.get("sec", INFINITE_SEC)), int(value.get("nsec", INFINITE_NSEC)))
            return QosDuration()

        def policy(value: Any, names: list[str]) -> str:
            # Version 8 and older wrote the rmw enum values as integers.
            if isinstance(value, int):
                return names[value] if 0 <= value < len(names) else "unknown"
            return str(value).lower()

        return cls(
            history=policy(data.get("history", "keep_last"), ["system_default", "keep_last", "keep_all"]),
            depth=int(data.get("depth", 0)),
            reliability=policy(data.get("reliability", "reliable"), ["system_default", "reliable", "best_effort"]),
            durability=policy(data.get("durability", "volatile"), ["system_default", "transient_local", "volatile"]),
            deadline=duration(data.get("deadline")),
            lifespan=duration(data.get("lifespan")),
            liveliness=policy(data.get("liveliness", "automatic"), ["system_default", "automatic", "", "manual_by_topic"]),
            liveliness_lease_duration=duration(data.get("liveliness_lease_duration")),
            avoid_ros_namespace_conventions=bool(data.get("avoid_ros_namespace_conventions", False)),
        )

    @classmethod
    def from_rclpy(cls, qos: Any) -> "QosProfile":
        """From an rclpy QoSProfile (duck-typed, so this module never imports rclpy)."""

        def duration(d: Any) -> QosDuration:
            ns = int(getattr(d, "nanoseconds", 0))
            if ns <= 0 or ns >= INFINITE_SEC * 10**9:  # rclpy's "default" 0 means infinite on the wire
                return QosDuration()
            return QosDuration(ns // 10**9, ns % 10**9)

        def name(policy: Any) -> str:
            return str(getattr(policy, "name", policy)).lower()

        return cls(
            history=name(qos.history),
            depth=int(qos.depth),
            reliability=name(qos.reliability),
            durability=name(qos.durability),
            deadline=duration(qos.deadline),
            lifespan=duration(qos.lifespan),
            liveliness=name(qos.liveliness),
            liveliness_lease_duration=duration(qos.liveliness_lease_duration),
            avoid_ros_namespace_conventions=bool(qos.avoid_ros_namespace_conventions),
        )


def qos_list_to_yaml(profiles: list[QosProfile]) -> str:
    """The channel-metadata string: a YAML list of profiles ('' for none, as rosbag2 writes)."""
    if not profiles:
        return ""
    return yaml.safe_dump([p.to_dict() for p in profiles], sort_keys=False, default_flow_style=False).strip()


def qos_list_from_yaml(value: Any) -> list[QosProfile]:
    """Parses a YAML string or an already-loaded list; unreadable input gives an empty list."""
    if isinstance(value, str):
        try:
            value = yaml.safe_load(value) if value.strip() else []
        except yaml.YAMLError:
            return []
    if not isinstance(value, list):
        return []
    return [QosProfile.from_dict(item) for item in value if isinstance(item, dict)]
