"""The fleet benchmark's observer: when each actor was exported and when each robot first acted with it.

An rclpy node of its own (own context, its subscriptions taken in a thread), outside the fleet it watches. It
subscribes to the actor topic (ddpg_ros_msgs/Policy, ACTOR_QOS) and to every robot's
`<ns>/action` (reliable with the recorder's deep queue, so that no answer, and no first answer
with a new version, is dropped when this process lags), and keeps:
  - per version, the Policy message's header.stamp (the trainer sets it just before it
    publishes, after actor.safetensors is written) and the mtime of actor.safetensors holding
    those bytes (checked by sha256), i.e. when the trainer's file write ended;
  - per robot and version, the source timestamp of the first Action carrying that
    policy_version: when that robot's policy_node published it (the middleware's stamp, the
    same host's clock as the trainer's header stamp).
Delivery latency = first action's source timestamp - the export's publish stamp. Split in two by
policy_node's own log line 'policy version V from TOPIC (... checked and loaded ...)', written
once the actor is in use (taken_from_log): publish -> taken, and taken -> first action (the
next observation's answer).
"""

from __future__ import annotations

import hashlib
import os
import re
import threading
import time
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import numpy as np
import rclpy
from ddpg_ros_msgs.msg import Action, Policy
from rclpy.context import Context
from rclpy.signals import SignalHandlerOptions

from ddpg_ros.ros import loop_qos, names
from ddpg_ros.ros.lean import LeanWait
from ddpg_ros.ros.stamps import NS_PER_S, stamp_ns

# rclpy's console format: [INFO] [<seconds>.<nanoseconds>] [<ns without the slash>.policy_node]: ...
TAKEN_LINE = re.compile(r"\[INFO\] \[(\d+)\.(\d{9})\] \[(\S*?)\.?policy_node\]: policy version (\d+) from ")


@dataclass
class Export:
    version: int
    published_ns: int  # the Policy message's header.stamp
    file_written_ns: int | None  # mtime of actor.safetensors with these bytes (None: already replaced)


@dataclass
class RobotActions:
    actions: int = 0
    first_ns: int | None = None  # the robot's first answer: it runs from here on
    last_ns: int | None = None
    last_sequence: int | None = None  # the writer's publication sequence number
    lost: int = 0  # gaps in it: answers this observer never got
    first_by_version: dict[int, int] = field(default_factory=dict)


class _TakeWithInfo(LeanWait):
    """LeanWait whose handlers get (msg, info): the source timestamp is the measurement."""

    @staticmethod
    def take(sub) -> int:
        n = 0
        while (taken := sub.handle.take_message(sub.msg_type, sub.raw)) is not None:
            sub.callback(*taken)
            n += 1
        return n


class FleetObserver:
    """Exports and first actions per version, taken in a thread of its own until close().

    Not rclpy's executor: it costs a few hundred microseconds of Python per message
    (ddpg_ros.ros.lean), and 400 actions/s of one lockstep Pendulum loop took 0.22 of this
    machine's 2 cores through it. The thread runs at the loop nodes' nice value: its lag
    changes no figure (the stamps are the senders'), and the deep reliable queue holds
    what it has not taken yet (gaps in the writers' sequence numbers are counted as lost).
    """

    def __init__(self, actor_topic: str, namespaces: list[str], nice: int):
        self.exports: dict[int, Export] = {}
        self.robots = {ns: RobotActions() for ns in namespaces}
        self.actor_file: Path | None = None  # set once the run folder exists
        self.nice = nice
        self.context = Context()
        rclpy.init(args=[], context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("fleet_benchmark_observer", context=self.context)
        subscriptions = [self.node.create_subscription(Policy, actor_topic, self._on_policy, loop_qos.ACTOR_QOS)]
        for ns in namespaces:
            subscriptions.append(self.node.create_subscription(
                Action, f"{ns}/{names.ACTION}", partial(self._on_action, ns), loop_qos.RECORDER_SUBSCRIBER))
        self.wait = _TakeWithInfo(self.context, subscriptions)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._take_until_stopped, daemon=True)
        self.thread.start()

    def _take_until_stopped(self) -> None:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), self.nice)  # this thread only (Linux)
        while not self._stop.is_set():
            self.wait.wait(0.2)

    def _on_policy(self, msg: Policy, info: dict) -> None:
        self.exports.setdefault(msg.version, Export(msg.version, stamp_ns(msg.header.stamp),
                                                    self._file_written_ns(msg.sha256)))

    def _file_written_ns(self, sha256: str) -> int | None:
        """When the actor file holding these bytes was written (None if it holds others by now)."""
        if self.actor_file is None:
            return None
        try:
            with self.actor_file.open("rb") as f:
                written_ns = os.fstat(f.fileno()).st_mtime_ns
                data = f.read()
        except OSError:
            return None
        return written_ns if hashlib.sha256(data).hexdigest() == sha256 else None

    def _on_action(self, ns: str, msg: Action, info: dict) -> None:
        sent_ns = info["source_timestamp"] or time.time_ns()  # 0: the middleware gave none
        robot = self.robots[ns]
        sequence = info["publication_sequence_number"]
        if robot.last_sequence is not None and sequence > robot.last_sequence + 1:
            robot.lost += sequence - robot.last_sequence - 1
        robot.last_sequence = sequence
        robot.actions += 1
        robot.first_ns = robot.first_ns or sent_ns
        robot.last_ns = sent_ns
        robot.first_by_version.setdefault(msg.policy_version, sent_ns)

    def others_publishing(self, actor_topic: str, discovery_s: float = 2.0) -> bool:
        """Whether anything publishes actors on this domain before the fleet starts."""
        time.sleep(discovery_s)
        return self.node.count_publishers(actor_topic) > 0

    def close(self) -> None:
        """Take what is still queued, then go."""
        self._stop.set()
        self.thread.join(10)
        while self.wait.wait(0.0):
            pass
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def percentiles_ms(values_ns: list[int]) -> dict:
    if not values_ns:
        return {"n": 0}
    ms = np.asarray(values_ns, dtype=np.float64) / 1e6
    return {"n": len(ms), "p50_ms": round(float(np.percentile(ms, 50)), 2),
            "p99_ms": round(float(np.percentile(ms, 99)), 2), "max_ms": round(float(ms.max()), 2)}


def robot_latencies(exports: dict[int, Export], robot: RobotActions) -> tuple[list[int], dict]:
    """Delivery latencies (ns) of the versions exported while the robot ran, and what became of the others:
    superseded (a later version reached it first) or exported after its last answer."""
    latencies, superseded, after_last = [], 0, 0
    if robot.first_ns is None:
        return latencies, {"superseded": 0, "after_last_action": 0}
    for version, export in sorted(exports.items()):
        if export.published_ns < robot.first_ns:
            continue  # before the robot ran: it started with the newest actor then, not delivered to it
        first = robot.first_by_version.get(version)
        if first is not None:
            latencies.append(first - export.published_ns)
        elif export.published_ns > robot.last_ns:
            after_last += 1
        else:
            superseded += 1
    return latencies, {"superseded": superseded, "after_last_action": after_last}


def taken_from_log(log_text: str) -> dict[str, dict[int, int]]:
    """{namespace: {version: when its policy_node logged it in use (ns)}} from the nodes' log."""
    taken: dict[str, dict[int, int]] = {}
    for sec, nsec, logger_ns, version in TAKEN_LINE.findall(log_text):
        namespace = "/" + logger_ns.replace(".", "/")
        taken.setdefault(namespace, {}).setdefault(int(version), int(sec) * NS_PER_S + int(nsec))
    return taken


def taken_latencies(exports: dict[int, Export], robot: RobotActions, taken: dict[int, int]) -> tuple[list, list]:
    """(publish -> taken, taken -> first action) in ns, for the versions delivery counts."""
    to_taken, to_action = [], []
    for version, export in exports.items():
        first, at = robot.first_by_version.get(version), taken.get(version)
        if first is not None and at is not None and robot.first_ns is not None and export.published_ns >= robot.first_ns:
            to_taken.append(at - export.published_ns)
            to_action.append(first - at)
    return to_taken, to_action


def delivery_summary(observer: FleetObserver, taken: dict[str, dict[int, int]]) -> dict:
    """Latency percentiles over every robot and version, their two parts, per robot, and the
    file-write-to-publish gap; the raw stamps too (ns)."""
    pooled, to_taken, to_action, per_robot = [], [], [], {}
    for ns, robot in observer.robots.items():
        latencies, missed = robot_latencies(observer.exports, robot)
        parts = taken_latencies(observer.exports, robot, taken.get(ns, {}))
        pooled, to_taken, to_action = pooled + latencies, to_taken + parts[0], to_action + parts[1]
        per_robot[ns] = {"actions": robot.actions, "lost": robot.lost, **percentiles_ms(latencies), **missed,
                         "first_action_ns": robot.first_by_version}
    write_gaps = [e.published_ns - e.file_written_ns for e in observer.exports.values() if e.file_written_ns]
    return {"exports_seen": len(observer.exports), "delivery": percentiles_ms(pooled),
            "publish_to_taken": percentiles_ms(to_taken), "taken_to_first_action": percentiles_ms(to_action),
            "file_written_to_publish": percentiles_ms(write_gaps), "per_robot": per_robot,
            "exports": [vars(e) for e in sorted(observer.exports.values(), key=lambda e: e.version)]}
