"""The recorder's parameters: one list, declared and checked by ddpg_ros.ros.parameters.

All are read-only: a bag is set up once, at start-up.
"""

from rclpy.exceptions import InvalidNamespaceException
from rclpy.parameter import Parameter
from rclpy.validate_namespace import validate_namespace

from ddpg_ros.ros.parameters import ParameterSpec, at_least, one_of, parameters_class, positive

COMPRESSIONS = ("zstd", "lz4", "none")


def loop_namespaces(namespaces: list[str]) -> str | None:
    """Why `namespaces` cannot name the loops to record (each an absolute namespace, none twice), or None."""
    for namespace in namespaces:
        try:
            validate_namespace(namespace)
        except InvalidNamespaceException as exc:  # its message also draws a caret under the name: first line only
            reason = str(exc).splitlines()[0].removeprefix("Invalid namespace: ").rstrip(":")
            return f"must be absolute ROS namespaces ('/robot1'): {namespace!r}: {reason}"
    twice = sorted({n for n in namespaces if namespaces.count(n) > 1})
    return f"must name each loop once: {', '.join(twice)} given twice" if twice else None


PARAMETERS = (
    ParameterSpec("output", "", "bag directory to create (must not exist or be empty); '' = rosbag2_<date>-<time>"),
    ParameterSpec("topics", Parameter.Type.STRING_ARRAY, "extra topics, recorded once a publisher appears"),
    ParameterSpec("compression", "zstd", "chunk compression: zstd | lz4 | none", check=one_of(*COMPRESSIONS)),
    ParameterSpec("chunk_size", 1 << 20, "bytes (uncompressed) at which a chunk is closed", check=at_least(1)),
    ParameterSpec("max_file_size", 0, "split into a new .mcap at this many bytes; 0 = never", check=at_least(0)),
    ParameterSpec("max_file_duration", 0.0, "split into a new .mcap after this many seconds; 0 = never",
                  check=at_least(0.0)),
    ParameterSpec("flush_period", 0.5, "seconds between chunk flushes (what a SIGKILL can lose at most)",
                  check=positive),
    ParameterSpec("discovery_period", 0.5, "seconds between looks for publishers of the extra topics",
                  check=positive),
    ParameterSpec("qos_depth", 10000, "queue depth of every subscription", check=at_least(1)),
    ParameterSpec("stats_file", "", "write message counts as JSON here at exit"),
    ParameterSpec("record_loop", True, "record observation and action (false: only 'topics')"),
    ParameterSpec("namespaces", Parameter.Type.STRING_ARRAY,
                  "loops to record: <ns>/observation and <ns>/action of each ('/robot1'); unset = this node's own",
                  check=loop_namespaces),
    ParameterSpec("diagnostics_period", 1.0, "seconds between /diagnostics messages", check=positive),
)
RecorderParameters = parameters_class("RecorderParameters", PARAMETERS)
