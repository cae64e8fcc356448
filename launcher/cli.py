"""`launcher DESCRIPTION.yaml`: start the nodes of a launch description (the format is in
ddpg_ros.ros.launch_description), forward Ctrl-C, stop them all when one exits.

    launcher launch/loop.yaml --namespace /robot1 --set policy_node.checkpoint=actor.safetensors
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import yaml

from ddpg_ros.ros.launch_description import LaunchError, apply_overrides, find_executable, parse_description
from launcher.supervisor import Supervisor


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="launcher", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("description", type=Path, help="YAML launch description (see launch/loop.yaml)")
    parser.add_argument("--namespace", "-n", default=None, help="namespace for every node, e.g. /robot1")
    parser.add_argument("--set", "-s", action="append", default=[], metavar="NODE.PARAM=VALUE",
                        help="override a parameter (repeatable)")
    parser.add_argument("--grace", type=float, default=10.0, help="seconds a node gets to stop after SIGINT")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        specs = parse_description(yaml.safe_load(args.description.read_text()))
        apply_overrides(specs, args.set, args.namespace)
        for spec in specs:
            find_executable(spec.executable)
    except (OSError, yaml.YAMLError, LaunchError) as exc:
        print(f"launcher: {exc}", file=sys.stderr)
        return 2
    return Supervisor(specs, grace_s=args.grace, log=lambda m: print(m, flush=True)).run()
