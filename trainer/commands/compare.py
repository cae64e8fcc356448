"""a table of several run folders and their curves in one PNG

`trainer compare runs/a runs/b` reads each folder's summary.json and learning curve, as
`trainer gym` and `trainer bags` leave them.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from trainer.compare import load_runs, plot_curves, table


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("runs", type=Path, nargs="+", metavar="RUN", help="run folders (with summary.json)")
    parser.add_argument("--plot", type=Path, metavar="FILE.png", help="the learning curves, one line per run")


def main(args: argparse.Namespace) -> int:
    runs = load_runs(args.runs)
    print(table(runs))
    if args.plot is not None:
        plot_curves(runs, args.plot)
        print(f"wrote {args.plot}")
    return 0
