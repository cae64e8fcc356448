"""Whom the loop waits for before its first observation: a policy, and a recorder if asked.

A policy is a node that subscribes to `observation` and publishes `action`; a recorder is
another node that subscribes to both. Seeing a recorder's subscriptions in the graph is not
enough: whether the policy's action publisher has matched the recorder is known only to
those two, and under load (CI, 2 cores) that match came 1.7 s after the sim saw both, so the
first 170 actions of a 100 Hz run were missing from the bag. The project's recorder says on
/diagnostics which loops have a matched publisher on all their topics (status `<node>: recording`,
value `matched_loops`: a fleet's recorder of several loops names this one while another robot is
down; a reporter without it says `loop_matched` of its one loop); a recorder that never reports
(`ros2 bag record`) is trusted after SILENT_RECORDER_GRACE_S.
"""

from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray

from ddpg_ros.ros import diagnostics, loop_qos, names

UNKNOWN_NODE_NAME = "_NODE_NAME_UNKNOWN_"  # rmw's name for an endpoint whose node is not yet known
SILENT_RECORDER_GRACE_S = 5.0


def fully_qualified(nodes: set) -> set[str]:
    return {f"{ns.rstrip('/')}/{name}" for ns, name in nodes}


def policies_and_recorders(node, obs_topic: str, action_topic: str) -> tuple[set[str], set[str]]:
    """(nodes that answer: publish actions and read observations, other nodes that read both).

    Endpoints seen before their node's name carry a placeholder name; they prove nothing."""
    def nodes(endpoints) -> set[str]:
        return fully_qualified({(i.node_namespace, i.node_name) for i in endpoints
                                if i.node_name != UNKNOWN_NODE_NAME})

    listening = nodes(node.get_subscriptions_info_by_topic(obs_topic))
    answering = nodes(node.get_publishers_info_by_topic(action_topic)) & listening
    recording = nodes(node.get_subscriptions_info_by_topic(action_topic)) & listening
    return answering, recording - answering


class RecorderReports:
    """What recorders say on /diagnostics: which have matched publishers on all of this loop's topics."""

    def __init__(self, node, loop: str):
        """`loop`: this loop's namespace ('/robot2'; '/' for the root), as matched_loops names it."""
        self.node, self.loop = node, loop
        self.matched: set[str] = set()
        self.reporting: set[str] = set()
        self.first_seen: dict[str, float] = {}
        self.subscription = node.create_subscription(
            DiagnosticArray, names.DIAGNOSTICS, self._on_diagnostics, loop_qos.DIAGNOSTICS_QOS)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            node_name, _, role = status.name.rpartition(": ")
            if role != diagnostics.RECORDING:
                continue
            self.reporting.add(node_name)
            values = {kv.key: kv.value for kv in status.values}
            if diagnostics.MATCHED_LOOPS in values:
                matched = self.loop in values[diagnostics.MATCHED_LOOPS].split(",")
            else:
                matched = values.get(diagnostics.LOOP_MATCHED) == "true"
            if matched:
                self.matched.add(node_name)
            else:
                self.matched.discard(node_name)

    def ready(self, recorders: set[str]) -> set[str]:
        """The recorders among `recorders` that will record from the first message on."""
        now = time.monotonic()
        for name in recorders:
            self.first_seen.setdefault(name, now)
        silent = {n for n in recorders - self.reporting if now - self.first_seen[n] >= SILENT_RECORDER_GRACE_S}
        return (recorders & self.matched) | silent

    def close(self) -> None:
        """Stop listening: the loop's own diagnostics need not come back to it."""
        self.node.destroy_subscription(self.subscription)
