"""`trainer`: train DDPG in-process on gymnasium (`gym`) or offline from bags (`bags`), evaluate
a policy file (`eval`), export it to ONNX (`export`), write an env's policy_node interface file
(`interface`), check a task file (`check-task`), measure a policy's robustness to noise, delay
and drops (`robustness`), compare runs (`compare`), or make a key pair for signed actors (`keys`).

Each command is one module of trainer/commands/, its docstring its help. Every bad input is
reported as `trainer: error: ...` with exit status 2, before anything on disk is touched.
"""

from __future__ import annotations

import argparse
import sys
from types import ModuleType
from typing import NoReturn

from ddpg_ros.errors import UserInputError
from ddpg_ros.malloc_tuning import keep_freed_memory
from trainer.commands import bags, check_task, compare, evaluate, export, gym, interface, keys, robustness

COMMANDS: dict[str, ModuleType] = {
    "gym": gym, "bags": bags, "eval": evaluate, "export": export, "interface": interface,
    "check-task": check_task, "robustness": robustness, "compare": compare, "keys": keys,
}


def first_paragraph(docstring: str) -> str:
    """A docstring's first paragraph as one line: what `trainer --help` shows of it."""
    return " ".join(docstring.split("\n\n")[0].split())


class TrainerParser(argparse.ArgumentParser):
    """argparse's errors (an option refused as it is parsed included) in the form of every other
    bad input: the usage line of the command they are in, then `trainer: error: ...`, exit 2."""

    def error(self, message: str) -> NoReturn:
        self.print_usage(sys.stderr)
        self.exit(2, f"trainer: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = TrainerParser(prog="trainer", description=first_paragraph(__doc__))
    sub = parser.add_subparsers(dest="command", required=True)
    for name, command in COMMANDS.items():
        command_parser = sub.add_parser(name, help=first_paragraph(command.__doc__))
        command.add_arguments(command_parser)
        command_parser.set_defaults(main=command.main)
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        keep_freed_memory()
        return args.main(args)
    # Only the user's mistakes are one line and exit 2; any other error (a ValueError of
    # torch or of this code included) is a bug and keeps its traceback.
    except UserInputError as exc:
        parser.exit(2, f"trainer: error: {exc}\n")


if __name__ == "__main__":
    sys.exit(main())
