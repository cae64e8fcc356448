"""The recorder's parameters: one list, declared and checked by ddpg_ros.ros.parameters.

All are read-only: a bag is set up once, at start-up.
"""

from rclpy.parameter import Parameter

from ddpg_ros.ros.parameters import ParameterSpec, at_least, one_of, parameters_class, positive

COMPRESSIONS = ("zstd", "lz4", "none")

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
    ParameterSpec("diagnostics_period", 1.0, "seconds between /diagnostics messages", check=positive),
)
RecorderParameters = parameters_class("RecorderParameters", PARAMETERS)
