"""What the recorder subscribes with: a message class for a type name, and a QoS that
matches every publisher and loses nothing."""

from __future__ import annotations

import importlib

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy


def import_message(type_name: str):
    """'pkg/msg/Type' -> the rclpy message class (a raw subscription still needs its type support)."""
    parts = type_name.split("/")
    if len(parts) != 3 or parts[1] != "msg":
        raise ValueError(f"not a message type: {type_name!r}")
    return getattr(importlib.import_module(f"{parts[0]}.msg"), parts[2])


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
