"""builtin_interfaces/Time stamps to and from integer nanoseconds (the loop's matching key)."""

from __future__ import annotations

from builtin_interfaces.msg import Time

NS_PER_S = 1_000_000_000


def stamp_ns(stamp: Time) -> int:
    """A header stamp as nanoseconds, exactly (no float on the way)."""
    return stamp.sec * NS_PER_S + stamp.nanosec


def time_msg(ns: int) -> Time:
    return Time(sec=ns // NS_PER_S, nanosec=ns % NS_PER_S)
