"""The recorder's parameters: one dataclass, declared and checked by ddpg_ros.ros.parameters.

All are read-only: a bag is set up once, at start-up.
"""

from __future__ import annotations

from dataclasses import dataclass

from ddpg_ros.parameter_spec import (LONGEST_WAIT_S, STRING_ARRAY, NodeParameterSet, above, at_least, one_of,
                                     parameter, user_path_text)

COMPRESSIONS = ("zstd", "lz4", "none")
# rclpy takes a QoS depth as a 32-bit integer (2**31 is a TypeError as a subscription is made, which
# for an extra topic is long after start); a million messages is 17 minutes of a 1 kHz loop.
MAX_QOS_DEPTH = 1_000_000


def loop_namespaces(namespaces: list[str]) -> str | None:
    """Why `namespaces` cannot name the loops to record (each an absolute namespace, none twice), or None."""
    # rmw's own rules and words; imported here, where only a node checks values, so that this
    # module imports without rclpy.
    from rclpy.exceptions import InvalidNamespaceException
    from rclpy.validate_namespace import validate_namespace

    for namespace in namespaces:
        try:
            validate_namespace(namespace)
        except InvalidNamespaceException as exc:  # its message also draws a caret under the name: first line only
            reason = str(exc).splitlines()[0].removeprefix("Invalid namespace: ").rstrip(":")
            return f"must be absolute ROS namespaces ('/robot1'): {namespace!r}: {reason}"
    twice = sorted({n for n in namespaces if namespaces.count(n) > 1})
    return f"must name each loop once: {', '.join(twice)} given twice" if twice else None


@dataclass(frozen=True)
class RecorderParameters(NodeParameterSet):
    output: str = parameter("", "bag directory to create (must not exist or be empty); '' = "
                            "rosbag2_<date>-<time>", check=user_path_text)
    topics: list[str] | None = parameter(STRING_ARRAY, "extra topics, recorded once a publisher appears")
    compression: str = parameter("zstd", "chunk compression: zstd | lz4 | none", check=one_of(*COMPRESSIONS))
    chunk_size: int = parameter(1 << 20, "bytes (uncompressed) at which a chunk is closed", check=at_least(1))
    max_file_size: int = parameter(0, "split into a new .mcap at this many bytes; 0 = never", check=at_least(0))
    max_file_duration: float = parameter(0.0, "split into a new .mcap after this many seconds; 0 = never",
                                         check=at_least(0.0))
    flush_period: float = parameter(0.5, "seconds between chunk flushes (what a SIGKILL can lose at most)",
                                    check=above(0.0, LONGEST_WAIT_S))
    discovery_period: float = parameter(0.5, "seconds between looks for publishers of the extra topics",
                                        check=above(0.0, LONGEST_WAIT_S))
    qos_depth: int = parameter(10000, "queue depth of every subscription", check=at_least(1, MAX_QOS_DEPTH))
    stats_file: str = parameter("", "write message counts as JSON here at exit", check=user_path_text)
    record_loop: bool = parameter(True, "record observation and action (false: only 'topics')")
    namespaces: list[str] | None = parameter(STRING_ARRAY, "loops to record: <ns>/observation and <ns>/action "
                                             "of each ('/robot1'); unset = this node's own",
                                             check=loop_namespaces)
    diagnostics_period: float = parameter(1.0, "seconds between /diagnostics messages",
                                          check=above(0.0, LONGEST_WAIT_S))
