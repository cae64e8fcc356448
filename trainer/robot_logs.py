"""`trainer bags BAG... --interface FILE.yaml`: transitions from a robot's log of standard topics.

At each recorded command (the interface's action topic) the observation is composed from the
newest message of each input topic sent before it (ddpg_ros.interface.messages, as
policy_node composes it live, max_age included), the action is read from the command, and the
next observation is the one composed at the next command. A message's send time is its MCAP
publish_time (rosbag2's send_timestamp; the project's recorder writes the middleware's source
timestamp), or its log time where the writer recorded none: the log times of different topics
are when the recorder's executor served each (in tests/test_task_robot_logs.py's lockstep loop,
186 of 399 transitions composed in log-time order joined states the sim never had or steps
apart). An episode ends where the commands pause longer than `episode_gap_s`, and at each
message of `episode_topic`; nothing crosses the end. The reward comes from the user's function
(trainer.rewards) or is the newest std_msgs/Float64 or Float32 on `reward_topic` sent between
the two commands.

A topic name without a leading slash (as `trainer interface` writes them: joint_states) is
the bag's /joint_states: a bag holds names resolved, and a relative name resolves so for a
node in the root namespace, as policy_node runs with that interface file unless remapped.

Bad messages inside good data (a missing joint, NaN, a wrong size, one that does not
deserialize) are skipped and counted by reason, and so are transitions with a NaN, an inf or a
value past ddpg_ros.bags.transitions.MAX_MAGNITUDE (a reward topic's, say); a bag without a
topic the interface needs, or a reward that fails, is a UserInputError before anything is
written. The files are read as the loop's own bags are (ddpg_ros.bags.mcap_scan: chunk by chunk,
each decompressed no larger than a fixed limit, damaged parts skipped with their problem).
"""

from __future__ import annotations

import heapq
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ddpg_ros.bags import Transitions
from ddpg_ros.bags.ingest import bags_under
from ddpg_ros.bags.mcap_scan import MessageBlock, McapScanner
from ddpg_ros.bags.reader import discover_files
from ddpg_ros.errors import UserInputError
from ddpg_ros.reward_function import RewardError, checked_reward, load_reward
from ddpg_ros.interface.file import Interface
from ddpg_ros.interface.message_types import import_message
from ddpg_ros.interface.messages import CommandReader, Composer, Rejected

REWARD_TYPES = ("std_msgs/msg/Float64", "std_msgs/msg/Float32")
NO_REWARD = "no_reward"          # no reward message between two commands
UNDECODABLE = "undecodable"      # the bytes did not deserialize as the channel's type
UNUSABLE_VALUES = "unusable_values"  # a transition with NaN, inf or a value past MAX_MAGNITUDE (Transitions.usable)
# What one scan of a file holds (and one chunk more): every file of a split bag is open at once in
# the merge by time, so about one chunk each, as the mcap library's reader held; a 100k-step log reads
# in 3.2 s (that reader: 5.4 s) at the same 182 MB peak.
SCAN_BYTES = 1 << 20
# Only a message logged after one sent this long after it comes out of place: the recorder's queues
# hold 10 s of a 1 kHz topic (qos_depth 10000), and a message that waited longer would be dropped.
REORDER_WINDOW_NS = 10 * 10**9


@dataclass
class LogReadOptions:
    interface: Interface
    reward: str | None = None        # MODULE:FUNCTION
    reward_topic: str | None = None
    episode_gap_s: float | None = None  # None: five control periods, estimated from the commands
    episode_topic: str | None = None


@dataclass
class RobotLogStats:
    files_read: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    messages: Counter = field(default_factory=Counter)  # per topic
    skipped: Counter = field(default_factory=Counter)   # per reason
    episodes: int = 0
    transitions: int = 0
    streams: dict = field(default_factory=dict)  # (the BagIngestor's; a log is one stream)

    def summary(self) -> str:
        return (f"{len(self.files_read)} files read; messages {dict(self.messages)}; {self.transitions} transitions "
                f"in {self.episodes} episodes; skipped {dict(self.skipped) or 'none'}")


@dataclass
class _Step:
    time_ns: int
    obs: np.ndarray
    action: np.ndarray


def _bag_topic(name: str) -> str:
    """The name a bag records `name` under: resolved as in the root namespace."""
    return name if name.startswith("/") else "/" + name


def _in_send_order(messages, window_ns: int = REORDER_WINDOW_NS):
    """`messages` (send time first) read in log-time order, in send-time order: each is let out once
    a message sent `window_ns` after it has been read (ties keep their log order)."""
    waiting: list = []
    newest_sent = 0
    for n, message in enumerate(messages):
        heapq.heappush(waiting, (message[0], n, message))
        newest_sent = max(newest_sent, message[0])
        while waiting[0][0] < newest_sent - window_ns:
            yield heapq.heappop(waiting)[2]
    while waiting:
        yield heapq.heappop(waiting)[2]


def _log_messages(paths: list[Path], topics: set[str], stats: RobotLogStats):
    """(send time ns, log time ns, topic, type name, CDR bytes) of `topics` from every file, in
    send-time order."""
    files = []
    for root in (bag for path in paths for bag in bags_under(Path(path))):
        found, notes = discover_files(root)
        stats.problems.extend(notes)
        files.extend(found)
    stats.files_read.extend(map(str, files))
    return _in_send_order(heapq.merge(*(_file_messages(f, topics, stats) for f in files), key=lambda item: item[1]))


def _file_messages(path: Path, topics: set[str], stats: RobotLogStats):
    """The messages of `topics` in one file, as _log_messages gives them, in log-time order within
    each chunk (a writer's chunks follow each other in time), SCAN_BYTES of chunks at a time."""
    scanner = McapScanner(path)
    while not (scanner.finished or scanner.broken):
        result = scanner.scan(max_bytes=SCAN_BYTES)
        stats.problems.extend(result.problems)
        for block in result.blocks:
            yield from _block_messages(block, scanner, topics)
        if not result.more:
            break


def _block_messages(block: MessageBlock, scanner: McapScanner, topics: set[str]):
    for i in np.argsort(block.log_time, kind="stable").tolist():
        channel = scanner.channels.get(int(block.channel_id[i]))
        if channel is None or channel.topic not in topics:
            continue
        schema = scanner.schemas.get(channel.schema_id)
        start = int(block.data_start[i])
        data = block.buffer[start:start + int(block.data_length[i])].tobytes()
        log_time, publish_time = int(block.log_time[i]), int(block.publish_time[i])
        yield publish_time or log_time, log_time, channel.topic, schema.name if schema else "", data


class RobotLogIngestor:
    """Reads the logs once (poll); the interface BagsTrainer uses of a BagIngestor."""

    def __init__(self, paths: list[Path], options: LogReadOptions, act_dim: int):
        self.paths, self.options = [Path(p) for p in paths], options
        self.interface = options.interface
        self.stats = RobotLogStats()
        self.obs_dim, self.act_dim = self.interface.obs_dim, act_dim
        self.commands = CommandReader(self.interface.action, act_dim)
        self._done = False
        self._reward = checked_reward(load_reward(options.reward), f"--reward {options.reward}") if options.reward else None

    def poll(self, final: bool = True) -> Transitions:
        """Everything, at the first poll (`final` is the BagIngestor's: a log is read once)."""
        if self._done:
            return Transitions.empty(self.obs_dim, self.act_dim)
        self._done = True
        steps, rewards_at = self._read()
        return self._assemble(steps, rewards_at)

    # --- reading -----------------------------------------------------------------------
    def _topics(self) -> dict[str, str]:
        topics = {t: type_name for t, type_name in self.interface.topics}
        topics[self.interface.action.topic] = self.interface.action.type_name
        if self.options.reward_topic:
            topics[self.options.reward_topic] = ""
        if self.options.episode_topic:
            topics[self.options.episode_topic] = ""
        return topics

    def _read(self) -> tuple[list[_Step | None], list[tuple[int, float]]]:
        """The commands in order (None marks an episode boundary), and (time, reward) messages."""
        from rclpy.serialization import deserialize_message  # lazy: only a robot's log needs ROS installed

        wanted = self._topics()
        as_given = {_bag_topic(t): t for t in wanted}  # the bag's names -> the interface's and options'
        classes: dict[str, type] = {}
        composer = Composer(self.interface)
        steps: list[_Step | None] = []
        rewards_at: list[tuple[int, float]] = []
        for time_ns, _, recorded, type_name, data in _log_messages(self.paths, set(as_given), self.stats):
            topic = as_given[recorded]
            self.stats.messages[topic] += 1
            if topic == self.options.episode_topic:
                steps.append(None)
                continue
            expected = wanted[topic] or type_name
            if topic == self.options.reward_topic and type_name not in REWARD_TYPES:
                raise RewardError(f"--reward-topic {topic} holds {type_name}, not one of {', '.join(REWARD_TYPES)}")
            try:
                msg_class = classes.get(expected) or classes.setdefault(expected, import_message(expected))
                msg = deserialize_message(data, msg_class)
            except Exception:  # rclpy raises RMWError for bytes that are not this type
                self.stats.skipped[UNDECODABLE] += 1
                continue
            if topic == self.options.reward_topic:
                rewards_at.append((time_ns, float(msg.data)))
            elif topic == self.interface.action.topic:
                steps.append(self._step(composer, time_ns, msg))
            else:
                composer.receive(topic, msg, time_ns * 1e-9)
        self._check_topics(wanted)
        return steps, rewards_at

    def _step(self, composer: Composer, time_ns: int, msg) -> _Step | None:
        try:
            obs = composer.compose(time_ns * 1e-9).copy()
            action = self.commands.read(msg)
        except Rejected as exc:
            self.stats.skipped[exc.reason] += 1
            return None
        return _Step(time_ns, obs, action)

    def _check_topics(self, wanted: dict[str, str]) -> None:
        missing = [t for t in wanted if t != self.options.episode_topic and not self.stats.messages[t]]
        if missing:
            raise UserInputError(f"{', '.join(map(str, self.paths))}: no messages on {', '.join(missing)}, which the "
                                 f"interface (or --reward-topic) needs; topics read: {dict(self.stats.messages)}"
                                 + "".join(f"\n  {p}" for p in self.stats.problems))

    # --- assembling --------------------------------------------------------------------
    def _episode_gap_ns(self, steps: list[_Step | None]) -> float:
        if self.options.episode_gap_s is not None:
            return self.options.episode_gap_s * 1e9
        times = np.array([s.time_ns for s in steps if s is not None], dtype=np.int64)
        intervals = np.diff(times)
        return 5.0 * float(np.median(intervals)) if len(intervals) else np.inf

    def _assemble(self, steps: list[_Step | None], rewards_at: list[tuple[int, float]]) -> Transitions:
        """Transitions between consecutive commands of an episode. None in `steps` (an episode_topic
        message, or a command that could not be used) breaks the chain, as a pause longer than the
        episode gap does, and as a terminal state does."""
        gap = self._episode_gap_ns(steps)
        reward_times = np.array([t for t, _ in rewards_at], dtype=np.int64)
        reward_values = np.array([r for _, r in rewards_at], dtype=np.float64)
        rows: list[tuple] = []
        episode, step_in_episode, previous = 0, 0, None
        for current in steps:
            if current is None or (previous is not None and current.time_ns - previous.time_ns > gap):
                episode, step_in_episode = episode + (previous is not None), 0
                previous = None
            if current is None:
                continue
            if previous is not None:
                row = self._transition(len(rows), previous, current, reward_times, reward_values)
                if row is not None:
                    rows.append((*row, episode, step_in_episode))
                    step_in_episode += 1
                    if row[4]:  # terminated: nothing continues from a terminal state
                        episode, step_in_episode, current = episode + 1, 0, None
            previous = current
        transitions = _transitions(rows, self.obs_dim, self.act_dim)
        usable = transitions.usable()
        if not usable.all():
            self.stats.skipped[UNUSABLE_VALUES] += int((~usable).sum())
            transitions = transitions.rows(usable)
        self.stats.episodes = len(set(transitions.episode.tolist()))
        self.stats.transitions = len(transitions)
        return transitions

    def _transition(self, index: int, before: _Step, after: _Step, reward_times, reward_values):
        """(obs, action, reward, next_obs, terminated), or None (counted) without a reward."""
        if self._reward is not None:
            reward, terminated = self._reward(index, before.obs, before.action, after.obs)
            return before.obs, before.action, reward, after.obs, terminated
        lo, hi = np.searchsorted(reward_times, [before.time_ns, after.time_ns], side="right")
        if hi <= lo:
            self.stats.skipped[NO_REWARD] += 1
            return None
        return before.obs, before.action, float(reward_values[hi - 1]), after.obs, False


def _transitions(rows: list[tuple], obs_dim: int, act_dim: int) -> Transitions:
    if not rows:
        return Transitions.empty(obs_dim, act_dim)
    obs, actions, rewards, next_obs, terminated, episode, step = zip(*rows)
    n = len(rows)
    return Transitions(
        np.asarray(obs, np.float32), np.asarray(actions, np.float32), np.asarray(rewards, np.float32),
        np.asarray(next_obs, np.float32), np.asarray(terminated, bool), np.zeros(n, bool),
        np.asarray(episode, np.uint32), np.asarray(step, np.uint32), np.zeros(n, np.uint32), np.zeros(n, bool))
