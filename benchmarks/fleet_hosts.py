"""The fleet of issue 23 across hosts, and the DDS traffic it makes per robot, on this one machine.

    sudo .venv/bin/python benchmarks/fleet_hosts.py --env Pendulum-v1 --rate 20
    sudo .venv/bin/python benchmarks/fleet_hosts.py --env HalfCheetah-v5 --rate 100

Each host is a network namespace on one switch (netns_hosts.Network; made here, deleted at the
end whatever happens): `learner` runs the recorder (namespaces:=[/robot1, ...]) and `trainer
bags --watch BAGS --publish-actor /ddpg_ros/actor` (as `make demo` does); `robot1..N` each run
a sim_node (realtime at --rate) and a policy_node with actor_topic:=/ddpg_ros/actor in /robotK.
Every process has what a real host's would: the same ROS_DOMAIN_ID and
ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET (ROS_STATIC_PEERS too with --static-peers), and here
FASTDDS_BUILTIN_TRANSPORTS=UDPv4, since all namespaces share one /dev/shm and Fast DDS's
shared-memory transport would carry the data past the network.

The run is three phases, each measured on every host's interface (fleet_traffic):
  idle    the trainer has exported its first actor, every policy_node has taken it across the
          network, the recorder runs, and no sim has started: nothing publishes, discovery alone;
  loop    the sims step: observations and actions reach the learner; --learning-starts keeps
          the trainer from updating, so no actor is exported;
  actors  the trainer learns and exports every --export-every updates: from one delivery at
          robot1 to --deliveries later; what robots receive beyond the loop phase is the actors.
It checks that the fleet works across the hosts (every policy_node took actors after its
first; the learner's bag and trainer hold every robot's loop), prints the tables (markdown)
and writes them with every figure to RUN/traffic.json. Exit 0 when all held, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

import fleet_traffic as traffic
from ddpg_ros.ros.launch_description import parameter_arguments
from netns_hosts import HostProcesses, Network, WaitError, namespaces_permitted

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
ACTOR_TOPIC = "/ddpg_ros/actor"  # demo.run's: one learner's actors for every loop
TAKEN = f"from {ACTOR_TOPIC} (env"  # policy_node's line for each actor it takes from the topic


class FleetError(Exception):
    """The run could not measure what it set out to; the message says why."""


def host_env(net: Network, host: str, domain: int, static_peers: bool = False) -> dict:
    """The environment of every process on `host`, as on a real machine of the fleet."""
    python_path = str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONPATH": python_path, "ROS_DOMAIN_ID": str(domain),
           "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}
    if static_peers:
        env["ROS_STATIC_PEERS"] = ";".join(address for name, address in net.addresses.items() if name != host)
    return env


def node_argv(exe: str, params: dict, namespace: str | None = None) -> list[str]:
    argv = [str(BIN / exe), "--ros-args", *parameter_arguments(params)]
    return argv + (["-r", f"__ns:={namespace}"] if namespace else [])


def learning_starts(args) -> int:
    """Transitions before the first update: the loop phase and its settling time, twice over."""
    return math.ceil(2 * args.rate * args.robots * (args.settle_s + args.phase_s))


class Fleet(HostProcesses):
    """The fleet's processes on `net`'s hosts, their logs in RUN/logs."""

    def __init__(self, net: Network, args, run: Path):
        super().__init__(net, lambda host: host_env(net, host, args.domain, args.static_peers), run / "logs", run)
        self.args, self.run = args, run
        self.robots = [f"robot{i}" for i in range(1, args.robots + 1)]

    def taken(self) -> dict[str, int]:
        return {robot: self.log(f"policy_{robot}").count(TAKEN) for robot in self.robots}

    def start_trainer(self) -> None:
        """On the learner; its first export (a fresh actor) is published at once."""
        args = self.args
        self.start("learner", "trainer", [
            sys.executable, "-m", "trainer.cli", "bags", "--watch", str(self.run / "bags"), "--env", args.env,
            "--out", str(self.run / "trainer"), "--updates", "1000000", "--export-every", str(args.export_every),
            "--learning-starts", str(learning_starts(args)), "--max-updates-per-transition", "1", "--seed", "0",
            "--threads", "1", "--no-progress", "--poll-every", "0.5", "--time-limit", "900",
            "--publish-actor", ACTOR_TOPIC], nice=10)  # the loops keep their rate on 2 cores

    def start_policies(self) -> None:
        for seed, robot in enumerate(self.robots, start=1):
            self.start(robot, f"policy_{robot}", node_argv("policy_node", {
                "actor_topic": ACTOR_TOPIC, "exploration": "gaussian", "exploration_sigma": 0.2, "seed": seed,
                "stats_file": str(self.logs / f"policy_{robot}.json")}, f"/{robot}"))

    def start_sims(self) -> None:
        """Started after the idle phase: a sim waiting for its recorder subscribes to /diagnostics,
        which every node publishes at 1 Hz, and those messages are not discovery."""
        for seed, robot in enumerate(self.robots, start=1):
            self.start(robot, f"sim_{robot}", node_argv("sim_node", {
                "env_id": self.args.env, "mode": "realtime", "rate_hz": float(self.args.rate), "seed": seed,
                "wait_for_recorder": True, "publish_joint_states": False,
                "stats_file": str(self.logs / f"sim_{robot}.json")}, f"/{robot}"))

    def start_recorder(self) -> None:
        self.start("learner", "recorder", node_argv("recorder", {
            "output": str(self.run / "bags" / "fleet"), "namespaces": [f"/{r}" for r in self.robots],
            "max_file_duration": 30.0, "flush_period": 0.5, "stats_file": str(self.run / "logs" / "recorder.json")}))

    def stop_all(self) -> dict[str, int]:
        """The trainer first (it exports its last actor), then the robots, then the recorder; exit codes."""
        return self.stop(["trainer"], [name for name in self.procs if name.startswith(("sim_", "policy_"))])


def measure(fleet: Fleet) -> list[traffic.Phase]:
    """Start the fleet phase by phase (the module's docstring) and measure each phase."""
    args, robots = fleet.args, fleet.robots
    hosts = ["learner", *robots]

    def now() -> traffic.Snapshot:
        return traffic.snapshot(fleet.net.counters, hosts, fleet.taken())

    def timed(name: str) -> traffic.Phase:
        time.sleep(args.settle_s)  # the joining participants' discovery is over
        start = now()
        time.sleep(args.phase_s)
        return traffic.Phase(name, start, now())

    fleet.start_trainer()
    fleet.wait_for("trainer", "trainer: waiting for data", 120)
    fleet.start_policies()
    for robot in robots:
        fleet.wait_for(f"policy_{robot}", TAKEN, 120)  # the first actor, from the trainer's transient-local writer
    fleet.start_recorder()
    idle = timed("idle")
    fleet.start_sims()
    for robot in robots:
        fleet.wait_for(f"sim_{robot}", "starting the loop", 120)
    loop = timed("loop")
    if any(loop.deliveries(robot) for robot in robots):
        raise FleetError(f"an actor was delivered in the loop phase: the trainer updated before "
                         f"{learning_starts(args)} transitions (--learning-starts)")

    # From the moment every robot has taken one more actor to the moment each has taken
    # --deliveries more: the phase holds those deliveries whole (exports came 1.3-2.2 s apart).
    def all_taken(count: int) -> traffic.Snapshot:
        for robot in robots:
            fleet.wait_for(f"policy_{robot}", TAKEN, 300, count=loop.end.taken[robot] + count)
        return now()

    start = all_taken(1)
    return [idle, loop, traffic.Phase("actors", start, all_taken(1 + args.deliveries))]


def check_fleet(fleet: Fleet, bag_totals: dict, codes: dict[str, int]) -> list[str]:
    """What did not hold of the fleet across hosts (empty: all did)."""
    # The trainer stopped by SIGINT exits 130 once it has exported its last actor.
    failures = [f"{name} exit code {code}" for name, code in codes.items()
                if code != 0 and not (name == "trainer" and code == 130)]
    loops = dict(re.findall(r"loop (/robot\d+): (\d+) transitions", fleet.log("trainer")))
    for robot, taken in fleet.taken().items():
        if taken < 2:
            failures.append(f"{robot}'s policy_node took {taken} actor(s) from {ACTOR_TOPIC}, not its first and more")
        for topic in ("observation", "action"):
            if not bag_totals.get(f"/{robot}/{topic}", {}).get("messages"):
                failures.append(f"the learner's bag holds no /{robot}/{topic}")
        if not int(loops.get(f"/{robot}", 0)):
            failures.append(f"trainer bags learned no transition of /{robot}")
    return failures


def report(fleet: Fleet, phases: list[traffic.Phase]) -> dict:
    """The tables (printed) and every figure (returned), from the phases and the learner's bag."""
    idle, loop, actors = phases
    bag = fleet.run / "bags" / "fleet"
    payload = traffic.bag_payload(bag, loop.start.wall_ns, loop.end.wall_ns)
    actor_payload = traffic.policy_message_size(fleet.run / "trainer" / "actor.safetensors", fleet.args.env)
    robots = [traffic.robot_traffic(robot, idle, loop, actors, payload, actor_payload) for robot in fleet.robots]
    print("\n".join(traffic.host_table(phases)))
    print()
    print("\n".join([*traffic.ROBOT_HEADER, *(robot.row() for robot in robots)]))
    share = traffic.learner_share(idle, loop, payload, fleet.robots)
    print(f"\nthe learner receives {share['rx_bytes_s'] / 1000:.1f} kB/s per robot in the loop phase (net of idle) "
          f"for {share['payload_bytes_s'] / 1000:.1f} kB/s of payload in {share['messages_s']:.0f} messages/s: "
          f"{share['dds_bytes_per_message']:.0f} B a message")
    sims = {robot: json.loads((fleet.run / "logs" / f"sim_{robot}.json").read_text()) for robot in fleet.robots}
    return {"env": fleet.args.env, "rate_hz": fleet.args.rate, "robots": fleet.args.robots,
            "static_peers": fleet.args.static_peers, "export_every": fleet.args.export_every,
            "phases": [{"name": p.name, "seconds": p.seconds, "rates": p.rates,
                        "deliveries": {r: p.deliveries(r) for r in fleet.robots}} for p in phases],
            "loop_payload": payload, "actor_payload_bytes": actor_payload,
            "per_robot": [vars(robot) for robot in robots], "learner_share": share,
            "sims": {robot: {key: stats[key] for key in ("steps", "achieved_rate_hz", "deadline_misses")}
                     for robot, stats in sims.items()}}


def run_fleet(args, run: Path) -> int:
    hosts = ["learner", *[f"robot{i}" for i in range(1, args.robots + 1)]]
    with Network(args.prefix, hosts) as net:
        print(f"fleet_hosts: hosts {net.addresses} on one switch; run folder {run}", flush=True)
        fleet = Fleet(net, args, run)
        try:
            phases = measure(fleet)
        except (WaitError, FleetError) as error:
            print(f"fleet_hosts: {error}", file=sys.stderr)
            return 1
        finally:
            codes = fleet.stop_all()
    bag_totals = traffic.bag_payload(run / "bags" / "fleet", 0, 2**63 - 1)
    failures = check_fleet(fleet, bag_totals, codes)
    result = report(fleet, phases) | {"bag_totals": bag_totals, "exit_codes": codes, "failures": failures}
    (run / "traffic.json").write_text(json.dumps(result, indent=1))
    for failure in failures:
        print(f"fleet_hosts: FAILED: {failure}", file=sys.stderr)
    outcome = "FAILED" if failures else "the fleet worked across hosts"
    print(f"fleet_hosts: {outcome}; figures in {run / 'traffic.json'}")
    return 1 if failures else 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Pendulum-v1")
    parser.add_argument("--rate", type=float, default=20.0, help="each sim_node's realtime steps/s")
    parser.add_argument("--robots", type=int, default=2)
    parser.add_argument("--phase-s", type=float, default=15.0, help="seconds of the idle and loop phases")
    parser.add_argument("--settle-s", type=float, default=5.0, help="seconds before each of them is measured")
    parser.add_argument("--deliveries", type=int, default=5, help="actor deliveries in the actors phase")
    parser.add_argument("--export-every", type=int, default=100, help="trainer bags --export-every")
    parser.add_argument("--domain", type=int, default=23, help="ROS_DOMAIN_ID of every host")
    parser.add_argument("--static-peers", action="store_true",
                        help="also set ROS_STATIC_PEERS on each host to the other hosts' addresses")
    parser.add_argument("--prefix", default=f"fleet{os.getpid()}", help="the namespaces' names start with this")
    parser.add_argument("--out", type=Path, default=ROOT / "runs", help="the run folder goes in here")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    why_not = namespaces_permitted()
    if why_not:
        print(f"fleet_hosts: error: cannot make network namespaces ({why_not}); run as root", file=sys.stderr)
        return 2
    run = args.out / datetime.now().strftime("fleet-hosts-%Y%m%d-%H%M%S")
    (run / "logs").mkdir(parents=True)
    (run / "bags").mkdir()
    signal.signal(signal.SIGTERM, signal.default_int_handler)  # a SIGTERM unwinds too: the namespaces go
    return run_fleet(args, run)


if __name__ == "__main__":
    sys.exit(main())
