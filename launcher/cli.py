"""`launcher DESCRIPTION.yaml`: start the nodes of a launch description (the format is in
ddpg_ros.ros.launch_description), forward Ctrl-C, stop them all when one exits.

    launcher launch/loop.yaml --namespace /robot1 --set policy_node.checkpoint=actor.safetensors
    launcher launch/fleet.yaml --robots 4 --set sim_node.env_id=HalfCheetah-v5
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import yaml

from ddpg_ros.ros.fleet_description import expand, make_missing_signing_keys, robots_only
from ddpg_ros.ros.launch_description import LaunchError, NodeSpec, find_executable, parse_description
from launcher.supervisor import Supervisor


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="launcher", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("description", type=Path, help="YAML launch description (see launch/loop.yaml)")
    parser.add_argument("--namespace", "-n", default=None,
                        help="namespace for every node, e.g. /robot1 (a fleet's robots: NAMESPACE/robot<k>)")
    parser.add_argument("--set", "-s", action="append", default=[], metavar="NODE.PARAM=VALUE",
                        help="override a parameter, or a process's option (repeatable)")
    # A string, checked with the description: a bad count is one line, as a bad --set is.
    parser.add_argument("--robots", metavar="N", help="a fleet (launch/fleet.yaml): N robots, /robot1 .. /robotN")
    parser.add_argument("--no-trainer", action="store_true",
                        help="a fleet's robots only, without its recorder and trainer (the learner runs on another "
                             "host)")
    parser.add_argument("--grace", type=float, default=10.0, help="seconds a node gets to stop after SIGINT")
    return parser


def read_specs(args: argparse.Namespace) -> list[NodeSpec]:
    """The nodes and processes to start, every override applied; LaunchError if it cannot be."""
    specs = expand(parse_description(yaml.safe_load(args.description.read_text())), args.set, args.namespace,
                   args.robots)
    if args.no_trainer:
        specs = robots_only(specs)
        if not specs:
            raise LaunchError("--no-trainer: this description has no robot_nodes")
    for spec in specs:
        find_executable(spec.executable)
    return specs


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        specs = read_specs(args)
        made = make_missing_signing_keys(specs)
    except (OSError, yaml.YAMLError, LaunchError) as exc:
        print(f"launcher: error: {exc}", file=sys.stderr)
        return 2
    for line in made:
        print(f"[launcher] {line}", flush=True)
    return Supervisor(specs, grace_s=args.grace, log=lambda m: print(m, flush=True)).run()
