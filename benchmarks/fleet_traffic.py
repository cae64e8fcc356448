"""What a fleet sends over the network: each host's interface counters over a phase of the run,
the payload (the messages' serialized bytes) over the same phase, and the table of the two.

The counters are the kernel's for the host's eth0 (netns_hosts.Network.counters): everything the
host's DDS participants sent to or got from the other hosts, with the RTPS, UDP, IP and Ethernet
headers, discovery, heartbeats and acknowledgements; the payload is what the bag holds of each
message (its CDR bytes) and the Policy message's serialized size.
"""

from __future__ import annotations

import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class Snapshot:
    """The counters of every host and the actors each robot had taken, at one moment."""

    wall_ns: int  # the clock the recorder stamps its log times with
    monotonic: float
    counters: dict[str, dict[str, int]]
    taken: dict[str, int]


def snapshot(counters_of, hosts: list[str], taken: dict[str, int]) -> Snapshot:
    return Snapshot(time.time_ns(), time.monotonic(), {host: counters_of(host) for host in hosts}, dict(taken))


@dataclass
class Phase:
    """The traffic between two snapshots: per host, bytes/s and packets/s each way."""

    name: str
    start: Snapshot
    end: Snapshot
    rates: dict[str, dict[str, float]] = field(init=False)

    def __post_init__(self) -> None:
        seconds = self.seconds
        self.rates = {host: {key: (self.end.counters[host][key] - value) / seconds for key, value in counts.items()}
                      for host, counts in self.start.counters.items()}

    @property
    def seconds(self) -> float:
        return self.end.monotonic - self.start.monotonic

    def deliveries(self, robot: str) -> int:
        """Actors `robot`'s policy_node took within the phase."""
        return self.end.taken[robot] - self.start.taken[robot]


def bag_payload(bag: Path, start_ns: int, end_ns: int) -> dict[str, dict[str, int]]:
    """Per topic, the messages the recorder received in [start_ns, end_ns) and their CDR bytes."""
    from mcap.reader import make_reader

    totals: dict[str, dict[str, int]] = defaultdict(lambda: {"messages": 0, "bytes": 0})
    for path in sorted(bag.glob("*.mcap")):
        with open(path, "rb") as stream:
            for _, channel, message in make_reader(stream).iter_messages(starting_at=start_ns, ending_before=end_ns):
                totals[channel.topic]["messages"] += 1
                totals[channel.topic]["bytes"] += len(message.data)
    return dict(totals)


def policy_message_size(actor: Path, env_id: str) -> int:
    """The serialized size of the ddpg_ros_msgs/Policy that carries `actor` (what the trainer publishes)."""
    import hashlib

    from ddpg_ros_msgs.msg import Policy
    from rclpy.serialization import serialize_message

    data = actor.read_bytes()
    message = Policy(version=1, env_id=env_id, sha256=hashlib.sha256(data).hexdigest())
    message.data = data
    return len(serialize_message(message))


def _kb(value: float) -> str:
    return f"{value / 1000:.1f}"


def host_table(phases: list[Phase]) -> list[str]:
    """Markdown rows: each phase's bytes and packets per second on each host's interface."""
    rows = ["| phase | host | rx kB/s | tx kB/s | rx packets/s | tx packets/s | UDP datagrams dropped, buffer full |",
            "|---|---|---:|---:|---:|---:|---:|"]
    for phase in phases:
        for host, rate in phase.rates.items():
            rows.append(f"| {phase.name} ({phase.seconds:.0f} s) | {host} | {_kb(rate['rx_bytes'])} | "
                        f"{_kb(rate['tx_bytes'])} | {rate['rx_packets']:.1f} | {rate['tx_packets']:.1f} | "
                        f"{rate['udp_rcvbuf_errors'] * phase.seconds:.0f} |")
    return rows


@dataclass
class RobotTraffic:
    """One robot host's share of the traffic."""

    robot: str
    discovery_bytes_s: float  # idle: rx + tx
    loop_tx_bytes_s: float  # all it sends while the loop runs: observations and actions, and its discovery
    loop_payload_s: float  # the observations' and actions' CDR bytes per second in the bag
    loop_messages_s: float
    actor_bytes: float  # rx per actor delivery, net of the loop phase's rx
    actor_payload: int  # the Policy message's serialized size
    exports_s: float

    def row(self) -> str:
        return (f"| {self.robot} | {_kb(self.discovery_bytes_s)} | {_kb(self.loop_tx_bytes_s)} | "
                f"{_kb(self.loop_payload_s)} | {self.loop_messages_s:.0f} | {_kb(self.actor_bytes)} | "
                f"{_kb(self.actor_payload)} | {100 * (self.actor_bytes / self.actor_payload - 1):.1f} % | "
                f"{self.exports_s:.2f} | {_kb(self.actor_bytes * self.exports_s)} |")


ROBOT_HEADER = ["| robot host | discovery, idle kB/s | tx while the loop runs kB/s | obs+actions payload kB/s | "
                "messages/s | actor kB per delivery | its payload kB | DDS adds | exports/s | actors kB/s |",
                "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]


def robot_traffic(robot: str, idle: Phase, loop: Phase, actors: Phase, payload: dict,
                  actor_payload: int) -> RobotTraffic:
    """`robot`'s figures from the three phases and the bag's payload over the loop phase."""
    ns = f"/{robot}"
    deliveries = actors.deliveries(robot)
    loop_parts = [payload.get(f"{ns}/{topic}", {"messages": 0, "bytes": 0}) for topic in ("observation", "action")]
    actor_rx = (actors.rates[robot]["rx_bytes"] - loop.rates[robot]["rx_bytes"]) * actors.seconds
    return RobotTraffic(
        robot=robot,
        discovery_bytes_s=idle.rates[robot]["rx_bytes"] + idle.rates[robot]["tx_bytes"],
        loop_tx_bytes_s=loop.rates[robot]["tx_bytes"],
        loop_payload_s=sum(part["bytes"] for part in loop_parts) / loop.seconds,
        loop_messages_s=sum(part["messages"] for part in loop_parts) / loop.seconds,
        actor_bytes=actor_rx / deliveries if deliveries else 0.0,
        actor_payload=actor_payload,
        exports_s=deliveries / actors.seconds)


def learner_share(idle: Phase, loop: Phase, payload: dict, robots: list[str]) -> dict[str, float]:
    """The loop traffic as the learner receives it, per robot: its rx in the loop phase net of the
    idle phase's, over the robots, and what that adds to the payload per message. Only the loop's
    messages come to the learner beyond the discovery, while a robot host also sends its
    discovery to the other robots, which grows when its sim starts: this is the cleaner figure."""
    rx = (loop.rates["learner"]["rx_bytes"] - idle.rates["learner"]["rx_bytes"]) / len(robots)
    parts = [payload.get(f"/{robot}/{topic}", {"messages": 0, "bytes": 0})
             for robot in robots for topic in ("observation", "action")]
    payload_s = sum(part["bytes"] for part in parts) / loop.seconds / len(robots)
    messages_s = sum(part["messages"] for part in parts) / loop.seconds / len(robots)
    return {"rx_bytes_s": rx, "payload_bytes_s": payload_s, "messages_s": messages_s,
            "dds_bytes_per_message": (rx - payload_s) / messages_s if messages_s else 0.0}
