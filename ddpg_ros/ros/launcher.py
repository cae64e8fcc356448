"""A launcher for pip installs, where ros2launch is not available (no rclpy needed).

It starts the nodes of a YAML description as child processes with their ROS parameters,
forwards SIGINT/SIGTERM to them, shuts them all down when one exits, and exits non-zero
when a node died (a non-zero exit code or a signal).

    launcher launch/loop.yaml --namespace /robot1 --set policy_node.checkpoint=actor.safetensors

The description:

    nodes:
      - executable: sim_node          # a console script of ddpg_ros (or any on PATH)
        name: sim_node                # optional, the ROS node name (default: executable)
        namespace: /robot1            # optional; --namespace sets it for every node
        parameters: {env_id: HalfCheetah-v5, mode: realtime}
        remappings: {action: /other/action}   # optional
        arguments: []                 # optional, extra command-line arguments
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml


class LaunchError(ValueError):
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


class Supervisor:
    def __init__(self, specs: list[NodeSpec], grace_s: float = 10.0, log=print):
        self.specs = specs
        self.grace_s = grace_s
        self.log = log
        self.children: list[tuple[NodeSpec, subprocess.Popen]] = []
        self.stop_signal: int | None = None

    def _on_signal(self, signum, frame) -> None:
        self.stop_signal = signum

    def run(self) -> int:
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            with tempfile.TemporaryDirectory(prefix="ddpg_ros_launch_") as tmp:
                for spec in self.specs:
                    cmd = command(spec, Path(tmp))
                    # Own session: a Ctrl-C in the terminal reaches the launcher only, which
                    # forwards it once, instead of every child getting it at the same time.
                    proc = subprocess.Popen(cmd, start_new_session=True)
                    self.log(f"[launcher] started {spec.namespace or ''}/{spec.name} (pid {proc.pid})")
                    self.children.append((spec, proc))
                return self._supervise()
        finally:
            self._stop_all(signal.SIGINT)
            for s, handler in old.items():
                signal.signal(s, handler)

    def _supervise(self) -> int:
        first_exit: tuple[NodeSpec, int] | None = None
        while self.stop_signal is None and first_exit is None:
            for spec, proc in self.children:
                code = proc.poll()
                if code is not None:
                    first_exit = (spec, code)
                    break
            time.sleep(0.05)
        if first_exit is not None:
            spec, code = first_exit
            self.log(f"[launcher] {spec.name} exited with {self._describe(code)}; stopping the others")
        else:
            self.log(f"[launcher] {signal.Signals(self.stop_signal).name}: stopping all nodes")
        codes = self._stop_all(signal.SIGINT)
        failed = [(spec.name, c) for (spec, _), c in zip(self.children, codes) if c != 0]
        for name, c in failed:
            self.log(f"[launcher] {name}: {self._describe(c)}")
        if first_exit is not None and first_exit[1] != 0:
            return first_exit[1] if first_exit[1] > 0 else 128 - first_exit[1]
        return 1 if failed else 0

    @staticmethod
    def _describe(code: int) -> str:
        return f"signal {signal.Signals(-code).name}" if code < 0 else f"exit code {code}"

    def _stop_all(self, first_signal: int) -> list[int]:
        return stop_processes([p for _, p in self.children], first_signal, self.grace_s)


def stop_processes(procs: list[subprocess.Popen], first_signal: int = signal.SIGINT,
                   grace_s: float = 10.0) -> list[int]:
    """Ask each running process to stop (`first_signal`), then SIGTERM, then SIGKILL; their exit codes."""
    for sig, wait_s in ((first_signal, grace_s), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
        running = [p for p in procs if p.poll() is None]
        if not running:
            break
        for p in running:
            try:
                p.send_signal(sig)
            except ProcessLookupError:
                pass
        end = time.monotonic() + wait_s
        while time.monotonic() < end and any(p.poll() is None for p in running):
            time.sleep(0.05)
    return [p.wait() for p in procs]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="launcher", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("description", type=Path, help="YAML launch description (see launch/loop.yaml)")
    parser.add_argument("--namespace", "-n", default=None, help="namespace for every node, e.g. /robot1")
    parser.add_argument("--set", "-s", action="append", default=[], metavar="NODE.PARAM=VALUE",
                        help="override a parameter (repeatable)")
    parser.add_argument("--grace", type=float, default=10.0, help="seconds a node gets to stop after SIGINT")
    args = parser.parse_args(argv)
    try:
        specs = parse_description(yaml.safe_load(args.description.read_text()))
        apply_overrides(specs, args.set, args.namespace)
        for spec in specs:
            find_executable(spec.executable)
    except (OSError, yaml.YAMLError, LaunchError) as exc:
        print(f"launcher: {exc}", file=sys.stderr)
        return 2
    return Supervisor(specs, grace_s=args.grace, log=lambda m: print(m, flush=True)).run()


if __name__ == "__main__":
    sys.exit(main())
