"""Launch descriptions: which nodes to start, with which parameters (no rclpy needed).

The launcher runs a YAML description; the latency tool and the demo build theirs in code.
Both become command lines the way `ros2 run` would type them:

    nodes:
      - executable: sim_node          # a console script of ddpg_ros (or any on PATH)
        name: sim_node                # optional, the ROS node name (default: executable)
        namespace: /robot1            # optional; --namespace sets it for every node
        parameters: {env_id: HalfCheetah-v5, mode: realtime}
        remappings: {action: /other/action}   # optional
        arguments: []                 # optional, extra command-line arguments
"""

from __future__ import annotations

import os
import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from ddpg_ros.errors import UserInputError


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


def parse_description(data: dict) -> list[NodeSpec]:
    if not isinstance(data, dict) or not isinstance(data.get("nodes"), list) or not data["nodes"]:
        raise LaunchError("a launch description needs a non-empty list under 'nodes'")
    specs = []
    for i, entry in enumerate(data["nodes"]):
        if not isinstance(entry, dict) or "executable" not in entry:
            raise LaunchError(f"nodes[{i}] needs an 'executable'")
        unknown = set(entry) - {"executable", "name", "namespace", "parameters", "remappings", "arguments"}
        if unknown:
            raise LaunchError(f"nodes[{i}] has unknown keys {sorted(unknown)}")
        specs.append(NodeSpec(
            executable=str(entry["executable"]), name=str(entry.get("name", entry["executable"])),
            namespace=str(entry.get("namespace", "") or ""),
            parameters=dict(entry.get("parameters") or {}), remappings=dict(entry.get("remappings") or {}),
            arguments=[str(a) for a in entry.get("arguments") or []],
        ))
    names = [(s.namespace, s.name) for s in specs]
    if len(set(names)) != len(names):
        raise LaunchError("two nodes share a name and namespace")
    return specs


def apply_overrides(specs: list[NodeSpec], overrides: list[str], namespace: str | None) -> None:
    by_name = {s.name: s for s in specs}
    for item in overrides:
        key, sep, value = item.partition("=")
        node, dot, param = key.partition(".")
        if not sep or not dot or not param:
            raise LaunchError(f"--set wants NODE.PARAM=VALUE, got {item!r}")
        if node not in by_name:
            raise LaunchError(f"--set {item!r}: no node named {node!r} (nodes: {sorted(by_name)})")
        # YAML typing, as `-p name:=value` does: 100 is an int, 1.0 a float, true a bool.
        by_name[node].parameters[param] = yaml.safe_load(value) if value else ""
    if namespace:
        for s in specs:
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


def command(spec: NodeSpec, params_dir: Path) -> list[str]:
    cmd = [find_executable(spec.executable), *spec.arguments, "--ros-args", "-r", f"__node:={spec.name}"]
    if spec.namespace:
        cmd += ["-r", f"__ns:={spec.namespace}"]
    for src, dst in spec.remappings.items():
        cmd += ["-r", f"{src}:={dst}"]
    if spec.parameters:
        path = params_dir / f"{spec.name}.yaml"
        # "/**" applies to the node whatever its final name and namespace.
        path.write_text(yaml.safe_dump({"/**": {"ros__parameters": spec.parameters}}))
        cmd += ["--params-file", str(path)]
    return cmd
