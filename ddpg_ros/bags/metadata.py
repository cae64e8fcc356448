"""metadata.yaml of a rosbag2 bag directory (format version 9, as Jazzy's rosbag2 writes it).

Writing: `ros2 bag info`, `ros2 bag play` and the rosbags library read this file to find the
bag's files and topics. Reading: we only take the list of files from it (to keep their
order); everything else comes from the .mcap files themselves, so a missing or stale
metadata.yaml (a killed recorder) costs nothing.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .msgdef import _ament_prefixes, normalize_type_name
from .offered_qos import QosProfile

METADATA_FILE = "metadata.yaml"
ROSBAG2_VERSION = 9  # Jazzy's rosbag2 writes version 9 (QoS as lists, type_description_hash, ros_distro)
ROS_DISTRO = "jazzy"


@dataclass
class TopicInfo:
    name: str
    type_name: str
    offered_qos_profiles: list[QosProfile] = field(default_factory=list)
    type_description_hash: str = ""
    serialization_format: str = "cdr"
    message_count: int = 0


@dataclass
class FileInfo:
    path: str  # relative to the bag directory
    starting_time_ns: int = 0
    duration_ns: int = 0
    message_count: int = 0


def type_description_hash(type_name: str) -> str:
    """The RIHS01 hash rosidl generated for a type (share/<pkg>/msg/<Type>.json), or '' if absent.

    rosbag2 records the hash the publisher announces; offline we take it from the installed
    type description, and leave it empty (as rosbag2 does for unknown types) otherwise.
    """
    package, namespace, base = normalize_type_name(type_name).split("/")
    for prefix in _ament_prefixes():
        candidate = prefix / "share" / package / namespace / f"{base}.json"
        if candidate.is_file():
            try:
                hashes = json.loads(candidate.read_text()).get("type_hashes", [])
            except (OSError, ValueError):
                return ""
            for entry in hashes:
                if entry.get("type_name") == f"{package}/{namespace}/{base}":
                    return str(entry.get("hash_string", ""))
    return ""


def render_metadata(
    topics: list[TopicInfo],
    files: list[FileInfo],
    compression_format: str = "",
    compression_mode: str = "",
    custom_data: dict[str, str] | None = None,
) -> str:
    timed = [f for f in files if f.message_count]
    start = min((f.starting_time_ns for f in timed), default=0)
    end = max((f.starting_time_ns + f.duration_ns for f in timed), default=0)
    info = {
        "version": ROSBAG2_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": max(0, end - start)},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": sum(t.message_count for t in topics),
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": t.name,
                    "type": t.type_name,
                    "serialization_format": t.serialization_format,
                    "offered_qos_profiles": [q.to_dict() for q in t.offered_qos_profiles],
                    "type_description_hash": t.type_description_hash,
                },
                "message_count": t.message_count,
            }
            for t in topics
        ],
        "compression_format": compression_format,
        "compression_mode": compression_mode,
        "relative_file_paths": [f.path for f in files],
        "files": [
            {
                "path": f.path,
                "starting_time": {"nanoseconds_since_epoch": f.starting_time_ns},
                "duration": {"nanoseconds": f.duration_ns},
                "message_count": f.message_count,
            }
            for f in files
        ],
        "custom_data": custom_data or None,
        "ros_distro": ROS_DISTRO,
    }
    return yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False, default_flow_style=False)


def read_listed_files(bag_dir: Path) -> tuple[list[str], str | None]:
    """The relative_file_paths of metadata.yaml and a problem description (None when it read fine)."""
    path = bag_dir / METADATA_FILE
    if not path.is_file():
        return [], f"{path}: missing (bag not closed cleanly?); scanning the .mcap files instead"
    try:
        data: Any = yaml.safe_load(path.read_text())
        info = data["rosbag2_bagfile_information"]
        listed = [str(p) for p in info.get("relative_file_paths") or []]
        storage = info.get("storage_identifier", "mcap")
    except (OSError, yaml.YAMLError, KeyError, TypeError, AttributeError) as exc:
        return [], f"{path}: unreadable ({type(exc).__name__}: {exc}); scanning the .mcap files instead"
    if storage != "mcap":
        return listed, f"{path}: storage {storage!r} is not mcap; only .mcap files are read"
    return listed, None
