"""The recorder node: the loop's topics, as serialized messages, into a rosbag2 bag (MCAP).

    recorder --ros-args -p output:=runs/x/bag -p topics:="['joint_states', '/diagnostics']"
    ros2 run ddpg_ros recorder --ros-args -r __ns:=/robot1 -p max_file_duration:=60.0

It subscribes with raw=True (the CDR bytes as they arrived; nothing is decoded) to
`observation` and `action` (relative names, so a namespace or a remap moves them with the
loop) and to every topic named in the `topics` parameter, and hands each message to
ddpg_ros.bags.BagWriter (rclpy-free) with its receive time (MCAP log_time) and, where the
SingleThreadedExecutor runs, the time its publisher sent it (the middleware's source
timestamp, MCAP publish_time, as rosbag2 records it). The receive times of different topics
are taken in the order the executor serves them, not the order they were sent: in the lockstep
cart-pole loop of tests/test_task_robot_logs.py, 135 of 401 commands had another joint_states
or gyro logged before them than the one sent before them; `trainer bags --interface` orders a
robot's topics by the send times.

Several loops into one bag (a fleet): `-p namespaces:="['/robot1', '/robot2']"` records
`<ns>/observation` and `<ns>/action` of each namespace in place of the node's own; the
bag's readers (ddpg_ros.bags) join each loop's observations with its own actions only.

Losing nothing: every subscription is reliable with a deep keep-last queue (qos_depth,
default 10000: ten seconds of a 1 kHz topic), which the loop's reliable publishers (depth
10000) back up. Where publishers already exist their offered QoS decides (best effort if any
offers only that, since a reliable subscription would not match it; transient local only if
all offer it); the extra topics are subscribed to once a publisher appears, as rosbag2 does.
The loop's topics are subscribed to at once with the loop's publisher QoS (volatile: a
late joiner gets current data, not a replay). To have the first message, start the sim with
wait_for_recorder: the recorder reports on /diagnostics (`<node>: recording`) loop_matched
once every loop topic, of every loop it records, has a matched publisher, and matched_loops,
the loops (namespaces) whose topics all have one; the sim waits for its own loop there (nodes
that start together can take seconds to match: docs/benchmarks.md), so a fleet's robot starts
while another is down.
What the publishers offered is written into the bag (metadata.yaml and the MCAP channel),
taken from the graph when a topic's first message arrives.

Stopping: SIGINT and SIGTERM stop the spin, the messages already received are taken from
the queues (spinning until none arrives for 0.2 s, 2 s at most; the log says how many), and
the bag is closed (.mcap summary and final metadata.yaml). A timer closes
the chunk in progress every `flush_period` seconds, so a SIGKILL loses at most that much.
One thread runs everything (the writer is not thread-safe): rclpy's C++ EventsExecutor
(rclpy.experimental; it takes far less CPU than the Python executor at the loop's rates:
benchmarks/recorder_stress.py, figures in docs/benchmarks.md) for the loop's topics, or the
SingleThreadedExecutor when extra topics are named (the EventsExecutor does not see
subscriptions made after it started, nor passes a callback the message info) or with
DDPG_ROS_RECORDER_EXECUTOR=single.

Exit codes: 0 after a stop by signal, 2 for a parameter or output path it cannot use.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections import Counter
from datetime import datetime
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile

from ddpg_ros.atomic import atomic_write_text
from ddpg_ros.bags import ACTION_TYPE, OBSERVATION_TYPE, BagWriter, BagWriterError, QosProfile
from ddpg_ros.errors import ConfigError
from ddpg_ros.ros import diagnostics, loop_qos, names
from ddpg_ros.interface.message_types import import_message
from ddpg_ros.ros.node_main import run_node
from ddpg_ros.ros.parameters import NodeParameters
from recorder.parameters import RecorderParameters
from recorder.subscriptions import subscription_qos

LOOP_TOPICS = {names.OBSERVATION: OBSERVATION_TYPE, names.ACTION: ACTION_TYPE}


def loop_topics(namespaces: list[str]) -> dict[str, str]:
    """The loop topics of these namespaces (none: the node's own, relative) -> their message types."""
    if not namespaces:
        return dict(LOOP_TOPICS)
    return {f"{namespace.rstrip('/')}/{topic}": type_name
            for namespace in namespaces for topic, type_name in LOOP_TOPICS.items()}


def default_bag_name() -> str:
    """rosbag2's default: rosbag2_YYYY_MM_DD-HH_MM_SS."""
    return datetime.now().strftime("rosbag2_%Y_%m_%d-%H_%M_%S")


class Recorder(Node):
    PARAMETERS_CLASS = RecorderParameters  # what --help lists (node_main.print_usage)

    def __init__(self):
        super().__init__("recorder")
        self.params = NodeParameters(self, RecorderParameters).current  # all read-only: a bag is set up once
        self.topics, self.loop_types = self._topics_to_record()
        self.path = Path(self.params.output or default_bag_name()).expanduser()
        self.events = uses_events_executor(loop_only=len(self.loop_types) == len(self.topics))
        self.writer = self._open_writer()

        self.use_sim_time = self.get_parameter("use_sim_time").value
        self._now = (lambda: self.get_clock().now().nanoseconds) if self.use_sim_time else time.time_ns
        self.counts: Counter[str] = Counter()
        self.subscriptions_: dict[str, object] = {}
        self.declared: set[str] = set()
        self.incompatible: Counter[str] = Counter()
        self.lost: Counter[str] = Counter()
        self.matched: Counter[str] = Counter()  # publishers matched per topic, as last reported

        for topic, type_name in self.loop_types.items():
            # The loop's topics are known: subscribe now, so the first message is not missed.
            self._subscribe(topic, type_name, expected=loop_qos.STREAM_PUBLISHER)
        self.create_timer(self.params.flush_period, self.writer.flush)
        # The matched event alone is not enough: under load a match was seen to raise no event
        # (the sim listed this recorder as a subscriber, the recorder never logged the match).
        self.create_timer(self.params.discovery_period, self._poll_matches)
        self.diag_pub = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, loop_qos.DIAGNOSTICS_QOS)
        self.create_timer(self.params.diagnostics_period, self._publish_diagnostics)
        if len(self.subscriptions_) < len(self.topics):
            self.create_timer(self.params.discovery_period, self._discover)
            self._discover()
        self.get_logger().info(
            f"recording {sorted(self.topics)} into {self.path} (compression {self.params.compression}, split at "
            f"{self.params.max_file_size or '-'} bytes / {self.params.max_file_duration or '-'} s, "
            f"flush every {self.params.flush_period} s)")

    def _topics_to_record(self) -> tuple[list[str], dict[str, str]]:
        """(every topic to record, resolved; the loop topics among them -> their message types)."""
        namespaces = self.params.namespaces or []
        if namespaces and not self.params.record_loop:
            raise ConfigError(f"namespaces {namespaces} are loops to record, and record_loop is false")
        loop = loop_topics(namespaces)
        wanted = (list(loop) if self.params.record_loop else []) + [t for t in self.params.topics or [] if t]
        if not wanted:
            raise ConfigError("nothing to record: record_loop is false and 'topics' is empty")
        try:
            resolved = {self.resolve_topic_name(t): t for t in wanted}  # resolved -> as given
        except Exception as exc:  # rclpy raises its own InvalidTopicNameException types
            raise ConfigError(f"bad topic name in {wanted}: {exc}") from exc
        known = {**LOOP_TOPICS, **loop}  # 'observation' among the extra topics is a loop topic too
        return list(resolved), {topic: known[given] for topic, given in resolved.items() if given in known}

    def _open_writer(self) -> BagWriter:
        try:
            return BagWriter(
                self.path, compression=self.params.compression, chunk_size=self.params.chunk_size,
                max_file_size=self.params.max_file_size, max_file_duration_s=self.params.max_file_duration,
                chunk_interval_s=self.params.flush_period, custom_data={"recorder": self.get_fully_qualified_name()},
            )
        except (BagWriterError, OSError) as exc:
            raise ConfigError(f"output {str(self.path)!r}: {exc}") from exc

    # --- subscriptions ---------------------------------------------------------------
    def _offered(self, topic: str) -> list:
        return [info.qos_profile for info in self.get_publishers_info_by_topic(topic)]

    def _subscribe(self, topic: str, type_name: str, expected: QoSProfile | None = None) -> None:
        msg_type = import_message(type_name)
        qos = subscription_qos(self._offered(topic), self.params.qos_depth, expected)
        events = SubscriptionEventCallbacks(
            incompatible_qos=lambda event, t=topic: self._on_incompatible(t, event),
            matched=lambda event, t=topic: self._on_matched(t, event),
            message_lost=lambda event, t=topic: self._on_lost(t, event))
        self.subscriptions_[topic] = self.create_subscription(
            msg_type, topic, self._callback(topic, type_name), qos, raw=True, event_callbacks=events)
        self.get_logger().info(f"subscribed to {topic} ({type_name}, {qos.reliability.name.lower()}, "
                               f"{qos.durability.name.lower()}, depth {qos.depth})")

    def _on_matched(self, topic: str, event) -> None:
        self._report_matches(topic, event.current_count)

    def _poll_matches(self) -> None:
        for topic, subscription in self.subscriptions_.items():
            self._report_matches(topic, subscription.get_publisher_count())

    def _report_matches(self, topic: str, count: int) -> None:
        """Log each new match once, whether the event or the poll saw it first."""
        if count == self.matched[topic]:
            return
        if count > self.matched[topic]:
            self.get_logger().info(f"{topic}: publisher matched ({count} now)")
        self.matched[topic] = count
        self._publish_diagnostics()  # at once: a sim may be waiting for loop_matched

    def _matched_loops(self) -> list[str]:
        """The loops (namespaces) whose every loop topic has a matched publisher."""
        loops: dict[str, list[str]] = {}
        for topic in self.loop_types:
            loops.setdefault(diagnostics.loop_namespace(topic), []).append(topic)
        return sorted(loop for loop, topics in loops.items() if all(self.matched[t] for t in topics))

    def _publish_diagnostics(self) -> None:
        unmatched = [t for t in self.loop_types if self.matched[t] == 0]
        values = {diagnostics.LOOP_MATCHED: str(bool(self.loop_types) and not unmatched).lower(),
                  diagnostics.MATCHED_LOOPS: ",".join(self._matched_loops()), "bag": str(self.path)}
        for topic in self.topics:
            values[f"{topic} publishers"] = self.matched[topic]
            values[f"{topic} messages"] = self.counts[topic]
        level, message = diagnostics.OK, "recording"
        if self.incompatible or self.lost:
            level, message = diagnostics.WARN, (f"incompatible QoS on {sorted(self.incompatible)}, "
                                                f"lost in the middleware on {sorted(self.lost)}")
        elif unmatched:
            message = f"no publisher matched yet on {unmatched}"
        status = diagnostics.status(f"{self.get_fully_qualified_name()}: {diagnostics.RECORDING}",
                                    "recorder", values, level, message)
        self.diag_pub.publish(diagnostics.array(self, [status]))

    def _on_lost(self, topic: str, event) -> None:
        # The middleware saw messages it could not deliver (never with reliable publishers).
        self.lost[topic] += event.total_count_change
        self.get_logger().error(f"{topic}: {event.total_count_change} messages lost in the middleware "
                                f"({event.total_count} in all)", throttle_duration_sec=1.0)

    def _on_incompatible(self, topic: str, event) -> None:
        self.incompatible[topic] += 1
        self.get_logger().error(f"{topic}: a publisher offers QoS incompatible with this recorder's "
                                f"({event.last_policy_kind}); its messages are not recorded")

    def _discover(self) -> None:
        for topic in self.topics:
            if topic in self.subscriptions_:
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            type_name = infos[0].topic_type
            try:
                self._subscribe(topic, type_name)
            except (ImportError, AttributeError, ValueError) as exc:
                self.get_logger().error(f"{topic}: cannot record type {type_name}: {exc}", throttle_duration_sec=10.0)

    def _declare(self, topic: str, type_name: str) -> None:
        """At the first message: the bag's topic entry, with the QoS its publishers offer."""
        offered = self._offered(topic)
        if not offered:  # the publisher left already: what we subscribed with is the best guess
            offered = [self.subscriptions_[topic].qos_profile]
        self.writer.add_topic(topic, type_name, [QosProfile.from_rclpy(q) for q in offered])
        self.declared.add(topic)

    def _callback(self, topic: str, type_name: str):
        write = self.writer.write
        counts = self.counts
        now = self._now

        def record(data: bytes, sent_ns: int | None) -> None:
            if topic not in self.declared:
                self._declare(topic, type_name)
            write(topic, type_name, data, now(), sent_ns)
            counts[topic] += 1

        if self.events:  # it calls back with the message only
            return lambda data: record(data, None)
        return lambda data, info: record(data, info["source_timestamp"] or None)  # 0: the middleware has none

    # --- running -------------------------------------------------------------------
    def statistics(self) -> dict:
        return {"bag": str(self.path), "messages": dict(self.counts), "total": sum(self.counts.values()),
                "files": [str(f) for f in self.writer.files], "incompatible_qos": dict(self.incompatible),
                "lost_in_middleware": dict(self.lost)}

    def run(self, stop) -> None:
        """Record until `stop` (a StopSignal), then take what the queues still hold: a signal
        only ends the spin."""
        executor = make_executor(self.context, events=self.events)
        executor.add_node(self)
        while not stop:
            executor.spin_once(timeout_sec=0.1)
        before, started = sum(self.counts.values()), time.monotonic()
        _drain(executor, self)
        # What the stop would have lost without the drain: a recorder 1.5 s behind a loaded
        # fleet's sims lost the last 635 of 12774 observations once.
        self.get_logger().info(f"stopping: {sum(self.counts.values()) - before} messages written while draining "
                               f"the queues ({time.monotonic() - started:.2f} s)")

    def close(self) -> None:
        """The bag finished, or removed where it holds no message (BagWriter.remove)."""
        if sum(self.counts.values()):
            self.writer.close()
            s = self.statistics()
            self.get_logger().info(f"closed {self.path}: {s['total']} messages {s['messages']} in {len(s['files'])} files")
        else:
            self.writer.remove()
            s = self.statistics()
            self.get_logger().info(f"closed {self.path}: no message recorded, so no bag is left there")
        if self.params.stats_file:
            atomic_write_text(self.params.stats_file, json.dumps(s, indent=2))


def uses_events_executor(loop_only: bool) -> bool:
    """Whether the recorder runs rclpy's C++ EventsExecutor (a fraction of the Python executor's
    overhead per message; still one thread): for the loop's topics alone, where this rclpy has it.
    It takes a node's entities when the node is added and does not see later ones (extra topics
    are subscribed to once their publishers appear), and it fails on a callback that takes the
    message info (SystemError: null argument to internal routine, rclpy 7.1)."""
    if not loop_only or os.environ.get("DDPG_ROS_RECORDER_EXECUTOR", "events") != "events":
        return False
    try:
        from rclpy.experimental import EventsExecutor  # noqa: F401
    except ImportError:
        return False
    return True


def make_executor(context, events: bool):
    if events:
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


def _drain(executor, node: Recorder, quiet_s: float = 0.2, limit_s: float = 4.0) -> None:
    """Take what the queues still hold: spin until nothing arrived for `quiet_s`, for at most
    `limit_s` (a publisher that goes on would keep it forever). 4 s is below the 5 s ros2 launch
    waits between SIGINT and SIGTERM; 2 s drained only 2711 of a 3000-message backlog on a
    loaded 2-core machine."""
    end = time.monotonic() + limit_s
    last_total, quiet_since = -1, time.monotonic()
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.02)
        total = sum(node.counts.values())
        if total != last_total:
            last_total, quiet_since = total, time.monotonic()
        elif time.monotonic() - quiet_since >= quiet_s:
            return


def main(args: list[str] | None = None) -> int:
    return run_node(Recorder, args, realtime=False)


if __name__ == "__main__":
    sys.exit(main())
