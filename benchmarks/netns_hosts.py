"""Several hosts on this one machine: a Linux network namespace per host, joined by a switch.

Needs root (`ip netns`). Each host is a namespace with an `eth0` (one end of a veth pair) and
its own address on SUBNET; the other ends are ports of a bridge inside a namespace of its own
(the switch), so nothing in the root namespace changes and no packet of the fleet reaches it.
The bridge floods multicast to every port (snooping off: there is no IGMP querier, and DDS's
discovery announcements must reach every host), and each host routes 224.0.0.0/4 out of eth0.
A host's `lo` is up: DDS delivers traffic between two processes of one host over it (the kernel
routes a packet for the host's own address through lo), so eth0's counters hold only what
crosses the network.

    with Network("fleet", ["learner", "robot1"]) as net:
        net.popen("robot1", ["sim_node", ...], env=..., ...)
        net.counters("robot1")   # {"rx_bytes": ..., "tx_bytes": ..., "rx_packets": ..., "tx_packets": ...}
"""

from __future__ import annotations

import json
import os
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

SUBNET = "10.231.0"  # a /24 of our own: it exists only inside the namespaces made here
MULTICAST = "224.0.0.0/4"


def _ip(*args: str) -> str:
    done = subprocess.run(["ip", *args], capture_output=True, text=True)
    if done.returncode != 0:
        raise OSError(f"ip {' '.join(args)}: {done.stderr.strip()}")
    return done.stdout


def namespaces_permitted() -> str | None:
    """None when this process may make network namespaces, else why not (one line)."""
    probe = f"ddpgprobe{os.getpid()}"
    try:
        _ip("netns", "add", probe)
    except (OSError, FileNotFoundError) as error:
        return str(error)
    _ip("netns", "del", probe)
    return None


@dataclass
class Network:
    """Hosts `names` (namespace PREFIX-NAME, address SUBNET.(10 + i)) on one switch, made on
    entry and deleted on exit, whatever happened in between."""

    prefix: str
    names: list[str]

    def __post_init__(self) -> None:
        self.switch = f"{self.prefix}-switch"
        self.addresses = {name: f"{SUBNET}.{10 + i}" for i, name in enumerate(self.names, start=1)}
        self.made: list[str] = []

    def namespace(self, host: str) -> str:
        return f"{self.prefix}-{host}"

    def __enter__(self) -> Network:
        try:
            self._make_switch()
            for i, host in enumerate(self.names, start=1):
                self._make_host(host, port=f"p{i}")
        except BaseException:
            self.delete()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.delete()

    def _add_namespace(self, namespace: str) -> None:
        _ip("netns", "add", namespace)
        self.made.append(namespace)
        _ip("-n", namespace, "link", "set", "lo", "up")

    def _make_switch(self) -> None:
        self._add_namespace(self.switch)
        _ip("-n", self.switch, "link", "add", "br0", "type", "bridge", "mcast_snooping", "0")
        _ip("-n", self.switch, "link", "set", "br0", "up")

    def _make_host(self, host: str, port: str) -> None:
        namespace = self.namespace(host)
        self._add_namespace(namespace)
        _ip("link", "add", "eth0", "netns", namespace, "type", "veth", "peer", "name", port, "netns", self.switch)
        _ip("-n", self.switch, "link", "set", port, "master", "br0", "up")
        _ip("-n", namespace, "addr", "add", f"{self.addresses[host]}/24", "dev", "eth0")
        _ip("-n", namespace, "link", "set", "eth0", "multicast", "on", "up")
        _ip("-n", namespace, "route", "add", MULTICAST, "dev", "eth0")

    def delete(self) -> None:
        """Every namespace made here (their veths go with them); the processes in them must be stopped first."""
        for namespace in reversed(self.made):
            subprocess.run(["ip", "netns", "del", namespace], capture_output=True)
        self.made.clear()

    def command(self, host: str, argv: list[str]) -> list[str]:
        """`argv` run on `host` (`ip netns exec` execs it: the process's pid is the program's)."""
        return ["ip", "netns", "exec", self.namespace(host), *argv]

    def popen(self, host: str, argv: list[str], **kwargs) -> subprocess.Popen:
        return subprocess.Popen(self.command(host, argv), **kwargs)

    def counters(self, host: str) -> dict[str, int]:
        """`host`'s eth0 byte and packet counters, both directions (the kernel's, as `ip -s link` shows),
        and the UDP datagrams its sockets dropped for a full receive buffer (RcvbufErrors)."""
        link = json.loads(_ip("-n", self.namespace(host), "-j", "-s", "link", "show", "dev", "eth0"))[0]
        stats = link["stats64"]
        counts = {f"{way}_{unit}": stats[way][unit] for way in ("rx", "tx") for unit in ("bytes", "packets")}
        return counts | {"udp_rcvbuf_errors": self._udp_counters(host)["RcvbufErrors"]}

    def _udp_counters(self, host: str) -> dict[str, int]:
        snmp = subprocess.run(self.command(host, ["cat", "/proc/net/snmp"]), capture_output=True, text=True,
                              check=True).stdout
        names, values = [line.split()[1:] for line in snmp.splitlines() if line.startswith("Udp:")]
        return dict(zip(names, map(int, values)))


class WaitError(Exception):
    """A process did not log what was waited for; the message says which and where its log is."""


class HostProcesses:
    """Programs started on a Network's hosts, by name, each logging to LOGS/NAME.log, with the
    environment `env_of(host)` gives."""

    def __init__(self, net: Network, env_of: Callable[[str], dict], logs: Path, cwd: Path):
        self.net, self.env_of, self.logs, self.cwd = net, env_of, logs, cwd
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, host: str, name: str, argv: list[str], nice: int = 0) -> None:
        log = open(self.logs / f"{name}.log", "w")
        prefix = ["nice", "-n", str(nice)] if nice else []
        self.procs[name] = self.net.popen(host, prefix + argv, env=self.env_of(host), cwd=self.cwd, stdout=log,
                                          stderr=subprocess.STDOUT)

    def log(self, name: str) -> str:
        return (self.logs / f"{name}.log").read_text()

    def wait_for(self, name: str, text: str, timeout_s: float, count: int = 1) -> None:
        """Until `name` has logged `text` `count` times; WaitError if it exits or the time is up first."""
        end = time.monotonic() + timeout_s
        while self.log(name).count(text) < count:
            exited = self.procs[name].poll() is not None
            if exited or time.monotonic() > end:
                state = f"exited ({self.procs[name].returncode})" if exited else f"did not in {timeout_s:.0f} s"
                raise WaitError(f"{name} {state} before logging {text!r} {count} time(s); see {self.logs}")
            time.sleep(0.05)

    def stop(self, *groups: list[str]) -> dict[str, int]:
        """Stop the named processes group by group (SIGINT, then harder: ddpg_ros.processes), any
        not named last; their exit codes."""
        from ddpg_ros.processes import stop_processes

        named = [name for group in groups for name in group]
        codes = {}
        for group in [*groups, [name for name in self.procs if name not in named]]:
            names = [name for name in group if name in self.procs]
            codes |= dict(zip(names, stop_processes([self.procs[name] for name in names], grace_s=30.0)))
        return codes
