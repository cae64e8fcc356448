"""the policy_node interface file that feeds an env's actor from joint_states and commands forward_command_controller

`trainer interface --env HalfCheetah-v5` says, for a MuJoCo env, which joint positions and
velocities make the actor's observation and which joints its action commands; policy_node reads
the file with `-p interface:=FILE`. For a task file (`--env task.yaml`) it is read from the
task's layout, its sensors on sensors/<name>; `--print` prints `trainer check-task`'s report instead.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ddpg_ros.atomic import atomic_write_text
from ddpg_ros.interface.for_env import interface_for_env
from ddpg_ros.interface.file import dump_interface
from trainer.commands.check_task import task_report


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--env", required=True,
                        help="a gymnasium MuJoCo id (HalfCheetah-v5, Hopper-v5, ...) or a task file (task.yaml)")
    output = parser.add_mutually_exclusive_group()
    output.add_argument("--out", type=Path, metavar="FILE", help="write here (default: print the file)")
    output.add_argument("--print", action="store_true", dest="print_report",
                        help="a task file: print trainer check-task's report instead of the interface file")
    parser.add_argument("--seed", type=int, default=0, help="with --print: seeds the random actions")


def main(args: argparse.Namespace) -> int:
    if args.print_report:
        print(task_report(args.env, args.seed))
        return 0
    text = dump_interface(interface_for_env(args.env))
    if args.out is None:
        print(text, end="")
        return 0
    atomic_write_text(args.out, text)
    print(f"wrote {args.out}: policy_node --ros-args -p interface:={args.out} -p checkpoint:=... "
          f"reads joint_states and commands forward_command_controller/commands")
    return 0
