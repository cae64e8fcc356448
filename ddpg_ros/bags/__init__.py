"""rosbag2 bags (metadata.yaml + MCAP, ros2 profile) written and read without rclpy.

Writing (a recorder hands over serialized CDR bytes, no decoding on the hot path)::

    with BagWriter("runs/x/bag", compression="zstd", max_file_size=64 << 20) as bag:
        bag.add_topic("/observation", OBSERVATION_TYPE, [QosProfile.from_rclpy(qos)])
        bag.write("/observation", OBSERVATION_TYPE, cdr_bytes, receive_time_ns)

Reading into transitions (actions stay in env units; normalise with ActionScaler)::

    transitions, stats = load_transitions(["runs/x/bag"])
    buffer.add_batch(*transitions.replay_arrays())

Incrementally, as a recorder splits files (for `trainer bags --watch`)::

    ingestor = BagIngestor(["runs/x/bag"])
    new = ingestor.poll()          # only what was added since the last poll
    ...
    rest = ingestor.close()        # settle what waited; ingestor.stats has the totals
"""

from .ingest import BagIngestor, IngestStats, StreamInfo, has_bag_data, load_transitions, loop_summaries
from .msgdef import ACTION_TYPE, OBSERVATION_TYPE, full_definition_text, rosbags_typestore
from .offered_qos import QosProfile
from .transitions import JoinStats, Transitions
from .writer import BagWriter, BagWriterError

__all__ = [
    "ACTION_TYPE",
    "OBSERVATION_TYPE",
    "BagIngestor",
    "BagWriter",
    "BagWriterError",
    "IngestStats",
    "JoinStats",
    "QosProfile",
    "StreamInfo",
    "Transitions",
    "full_definition_text",
    "has_bag_data",
    "load_transitions",
    "loop_summaries",
    "rosbags_typestore",
]
