"""QoS profiles of the loop.

Control subscribers keep only the newest sample: an old observation or action is worse
than none. Publishers are reliable with a deep history so that a recorder (which
subscribes reliably with a deep queue) loses nothing even when it lags a little.
"""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# What the sim and the policy publish on observation / action / joint_states: reliable with a
# deep history, so a recorder that lags a little loses nothing (reliability is negotiated per
# subscription; the control side's depth-1 queue does not slow the publisher down). Volatile:
# a late joiner (`ros2 topic echo`, Foxglove, a second recorder) gets current data, not a
# replay of the last 10000 messages. A recorder that must have the first message is waited
# for instead: sim_node's wait_for_recorder.
STREAM_PUBLISHER = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10000,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

# What a control loop subscribes with: newest sample only.
CONTROL_SUBSCRIBER = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

# What a recorder subscribes with: lose nothing.
RECORDER_SUBSCRIBER = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10000,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE)

# What sim_node subscribes to `action` with: every answer is checked against the current
# observation (episode, step, stamp), so a short queue costs nothing, and a flood of bad or
# foreign actions cannot push the policy's valid answer out of a depth-1 queue unseen;
# each message is taken, rejected with a reason and counted.
ACTION_GATE_SUBSCRIBER = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=100,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

# ddpg_ros_msgs/Policy on the actor topic (trainer --publish-actor TOPIC, policy_node actor_topic),
# publisher and subscribers alike: reliable and transient local with depth 1, so a policy_node that
# starts or restarts after an export gets the newest actor, and only that one, from the trainer's
# writer (DDS serves that history from its own threads: a subscriber started 3 s after the publish
# got the newest of two 300 kB actors intact with the publishing process never spinning).
ACTOR_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
