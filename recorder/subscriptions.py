"""What the recorder subscribes with: a QoS that matches every publisher and loses nothing."""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy


def subscription_qos(offered: list, depth: int, expected: QoSProfile | None = None) -> QoSProfile:
    """A lossless subscription QoS that matches every publisher in `offered` (rclpy profiles).

    Reliable unless a publisher offers best effort only (a reliable reader never matches a
    best-effort writer); transient local only if every publisher offers it (a transient-local
    reader never matches a volatile writer); keep last `depth`. With no publisher yet, the
    `expected` publishers' reliability and durability (the loop's own, for its topics).
    """
    reliability = expected.reliability if expected is not None else ReliabilityPolicy.RELIABLE
    durability = expected.durability if expected is not None else DurabilityPolicy.VOLATILE
    if offered:
        reliability, durability = ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE
        if any(q.reliability == ReliabilityPolicy.BEST_EFFORT for q in offered):
            reliability = ReliabilityPolicy.BEST_EFFORT
        if all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered):
            durability = DurabilityPolicy.TRANSIENT_LOCAL
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=reliability, durability=durability)
