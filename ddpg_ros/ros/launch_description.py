"""Launch descriptions: which nodes and processes to start, with which parameters (no rclpy needed).

The launcher runs a YAML description; the latency tool and the demo build theirs in code.
Both become command lines the way `ros2 run` would type them:

    nodes:
      - executable: sim_node          # a console script of ddpg_ros (or any on PATH)
        name: sim_node                # optional, the ROS node name (default: executable)
        namespace: /robot1            # optional; --namespace sets it for every node
        parameters: {env_id: HalfCheetah-v5, mode: realtime}
        remappings: {action: /other/action}   # optional
        arguments: []                 # optional, extra command-line arguments
    processes:                        # optional: programs that are no ROS node (no --ros-args)
      - executable: trainer
        arguments: [bags]             # first, as typed
        options: {watch: bags, publish_actor: /ddpg_ros/actor, no_progress: true}
                                      # --watch bags --publish-actor /ddpg_ros/actor --no-progress

`--set NAME.KEY=VALUE` sets a node's parameter or a process's option. A fleet (`robots:` and
`robot_nodes:`, one copy of those nodes per robot) is expanded by ddpg_ros.ros.fleet_description.
"""

from __future__ import annotations

import os
import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from ddpg_ros.errors import UserInputError

NODE_KEYS = {"executable", "name", "namespace", "parameters", "remappings", "arguments"}
PROCESS_KEYS = {"executable", "name", "arguments", "options"}


class LaunchError(UserInputError):
    """A launch description or override that cannot be used; the message says why."""


@dataclass
class NodeSpec:
    executable: str
    name: str
    namespace: str = ""
    parameters: dict = field(default_factory=dict)
    remappings: dict = field(default_factory=dict)
    arguments: list = field(default_factory=list)
    # A process is no ROS node: its command is executable, arguments, then options as --key value.
    process: bool = False
    options: dict = field(default_factory=dict)
    # The robot whose nodes these are (its namespace): they stop together, the rest go on; "" = the
    # launch's own, whose exit stops everything.
    group: str = ""

    @property
    def label(self) -> str:
        return self.name if self.process else f"{self.namespace}/{self.name}"


@dataclass
class Description:
    """A parsed description: `robot_nodes` are started once per robot (fleet_description)."""

    nodes: list[NodeSpec]
    processes: list[NodeSpec]
    robot_nodes: list[NodeSpec]
    robots: int | None

    @property
    def templates(self) -> list[NodeSpec]:
        """Every entry once, as --set addresses them by name."""
        return [*self.nodes, *self.robot_nodes, *self.processes]


def _entries(data: dict, key: str) -> list:
    entries = data.get(key) or []
    if not isinstance(entries, list):
        raise LaunchError(f"'{key}' must be a list")
    return entries


def _spec(entry, where: str, process: bool) -> NodeSpec:
    if not isinstance(entry, dict) or "executable" not in entry:
        raise LaunchError(f"{where} needs an 'executable'")
    unknown = set(entry) - (PROCESS_KEYS if process else NODE_KEYS)
    if unknown:
        raise LaunchError(f"{where} has unknown keys {sorted(unknown)}")
    return NodeSpec(
        executable=str(entry["executable"]), name=str(entry.get("name", entry["executable"])),
        namespace=str(entry.get("namespace", "") or ""),
        parameters=dict(entry.get("parameters") or {}), remappings=dict(entry.get("remappings") or {}),
        arguments=[str(a) for a in entry.get("arguments") or []], process=process,
        options=dict(entry.get("options") or {}),
    )


def parse_description(data: dict) -> Description:
    if not isinstance(data, dict):
        raise LaunchError("a launch description is a mapping with a list under 'nodes'")
    unknown = set(data) - {"nodes", "processes", "robot_nodes", "robots"}
    if unknown:
        raise LaunchError(f"unknown top-level keys {sorted(unknown)} (nodes, robot_nodes, robots, processes)")
    description = Description(
        nodes=[_spec(e, f"nodes[{i}]", False) for i, e in enumerate(_entries(data, "nodes"))],
        processes=[_spec(e, f"processes[{i}]", True) for i, e in enumerate(_entries(data, "processes"))],
        robot_nodes=[_spec(e, f"robot_nodes[{i}]", False) for i, e in enumerate(_entries(data, "robot_nodes"))],
        robots=data.get("robots"))
    if not description.nodes and not description.robot_nodes:
        raise LaunchError("a launch description needs a non-empty list under 'nodes' (or 'robot_nodes')")
    if description.robots is not None and not description.robot_nodes:
        raise LaunchError("'robots' needs 'robot_nodes': the nodes each robot runs")
    names = [(s.namespace, s.name) for s in description.nodes]
    if len(set(names)) != len(names):
        raise LaunchError("two nodes share a name and namespace")
    if description.robot_nodes or description.processes:  # --set finds these by name alone
        names = [s.name for s in description.templates]
        if len(set(names)) != len(names):
            raise LaunchError(f"two entries share a name: {sorted(n for n in set(names) if names.count(n) > 1)}")
    return description


def apply_overrides(specs: list[NodeSpec], overrides: list[str], namespace: str | None) -> None:
    by_name = {s.name: s for s in specs}
    for item in overrides:
        key, sep, value = item.partition("=")
        node, dot, param = key.partition(".")
        if not sep or not dot or not param:
            raise LaunchError(f"--set wants NODE.PARAM=VALUE, got {item!r}")
        if node not in by_name:
            raise LaunchError(f"--set {item!r}: no node named {node!r} (nodes: {sorted(by_name)})")
        spec = by_name[node]
        # YAML typing, as `-p name:=value` does: 100 is an int, 1.0 a float, true a bool.
        (spec.options if spec.process else spec.parameters)[param] = yaml.safe_load(value) if value else ""
    if namespace:
        for s in specs:
            if not s.process:
                s.namespace = namespace


def find_executable(name: str) -> str:
    """The console script beside this Python (the venv's bin) first, then PATH."""
    beside = Path(sys.executable).parent / name
    if beside.is_file() and os.access(beside, os.X_OK):
        return str(beside)
    found = shutil.which(name)
    if not found:
        raise LaunchError(f"executable {name!r} not found beside {sys.executable} or on PATH")
    return found


def parameter_arguments(params: dict) -> list[str]:
    """`-p name:=value` for each of `params`, as a user types them: the node reads each value as
    YAML (true a bool, 1.0 a float, [1.0, 2.0] a list), so a float keeps its point."""
    def text(value) -> str:
        if isinstance(value, bool):
            return "true" if value else "false"
        return repr(value) if isinstance(value, float | list) else str(value)

    return [arg for name, value in params.items() for arg in ("-p", f"{name}:={text(value)}")]


def process_arguments(spec: NodeSpec) -> list[str]:
    """A process's arguments, then each option as `--key-name value` (true: the flag alone;
    false or null: left out)."""
    words = list(spec.arguments)
    for key, value in spec.options.items():
        flag = "--" + key.replace("_", "-")
        if value is True:
            words.append(flag)
        elif value is not False and value is not None:
            words += [flag, str(value)]
    return words


def command(spec: NodeSpec, params_dir: Path) -> list[str]:
    if spec.process:
        return [find_executable(spec.executable), *process_arguments(spec)]
    cmd = [find_executable(spec.executable), *spec.arguments, "--ros-args", "-r", f"__node:={spec.name}"]
    if spec.namespace:
        cmd += ["-r", f"__ns:={spec.namespace}"]
    for src, dst in spec.remappings.items():
        cmd += ["-r", f"{src}:={dst}"]
    if spec.parameters:
        # One file per node: a fleet runs a sim_node in every robot's namespace.
        path = params_dir / f"{spec.label.strip('/').replace('/', '.')}.yaml"
        # "/**" applies to the node whatever its final name and namespace.
        path.write_text(yaml.safe_dump({"/**": {"ros__parameters": spec.parameters}}))
        cmd += ["--params-file", str(path)]
    return cmd
