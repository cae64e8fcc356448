"""Building /diagnostics messages from plain dicts of statistics."""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR

# The recorder's status is named "<node>: recording"; its LOOP_MATCHED value is "true" once every
# loop topic it records has a matched publisher, and MATCHED_LOOPS names the loops (namespaces,
# comma-separated) whose topics all have one: sim_node's wait_for_recorder waits for its own loop
# there, as a fleet's recorder is never matched to all of its loops while one robot is down.
RECORDING = "recording"
LOOP_MATCHED = "loop_matched"
MATCHED_LOOPS = "matched_loops"


def loop_namespace(topic: str) -> str:
    """The loop a resolved loop topic belongs to: '/robot1/observation' -> '/robot1', '/observation' -> '/'."""
    return topic.rpartition("/")[0] or "/"


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def status(name: str, hardware_id: str, values: dict, level=OK, message: str = "ok") -> DiagnosticStatus:
    return DiagnosticStatus(
        level=level, name=name, message=message, hardware_id=hardware_id,
        values=[KeyValue(key=str(k), value=_fmt(v)) for k, v in values.items()],
    )


def array(node, statuses: list[DiagnosticStatus]) -> DiagnosticArray:
    msg = DiagnosticArray(status=statuses)
    msg.header.stamp = node.get_clock().now().to_msg()
    return msg


def flatten(prefix: str, summary: dict) -> dict:
    """{"p50": 1.0} -> {"prefix_p50": 1.0}: diagnostics values are one flat key/value list."""
    return {f"{prefix}_{k}": v for k, v in summary.items()}
