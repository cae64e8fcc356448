"""`trainer` (the console script) and `python -m trainer`: a Ctrl-C while torch and the commands
import (about 3 s) is one line and exit 130, the status of a Ctrl-C later in a run; from there
on, a Ctrl-C is the run's own to handle (its stop summary, then 130). `--stop-status N` gives
either stop another status: a launch that stops the trainer passes 0, a clean finish."""

import os
import signal
import sys

from ddpg_ros.ros.node_start import stop_quietly_while_starting
from trainer.interrupts import INTERRUPTED, is_exit_status

_interrupts: list[int] = []


def _raise_interrupt(signum: int, frame) -> None:
    """Python's own handler, remembering that it ran, for the first SIGINT only: the run it
    stops saves its outputs and prints its summary, and later ones would cut that short. A
    terminal's Ctrl-C under `ros2 launch` comes twice, ms apart (the group's, then launch's to
    each process): the second landed in the fleet trainer's final export (1 of 2 Ctrl-Cs), which
    left no summary and exit 130 after 'trainer: interrupted'."""
    _interrupts.append(signum)
    if len(_interrupts) == 1:
        raise KeyboardInterrupt


def stop_status(argv: list[str]) -> int:
    """--stop-status's value, read before argparse (a Ctrl-C may come while torch imports);
    130 where it is not given as digits (argparse then says what is wrong with it)."""
    for i, word in enumerate(argv):
        if word == "--stop-status" and i + 1 < len(argv):
            value = argv[i + 1]
        elif word.startswith("--stop-status="):
            value = word.partition("=")[2]
        else:
            continue
        return int(value) if is_exit_status(value) else INTERRUPTED
    return INTERRUPTED


def main() -> int:
    status = stop_status(sys.argv[1:])
    stop_quietly_while_starting("trainer", (signal.SIGINT,), status=status)
    from trainer.cli import main as cli_main

    signal.signal(signal.SIGINT, _raise_interrupt)
    try:
        return cli_main()
    # A Ctrl-C outside a run's own stop: parsing the options, a command's lazy imports, its set-up.
    # Inside MuJoCo's extension's set-up it comes out as "ImportError: initialization failed" (2 of
    # 60 Ctrl-Cs 0.2-3 s into `trainer gym`). The import it cut may leave an extension half set
    # up, and finalizing that aborted Python (SIGABRT, "PyThreadState_Get: ... the GIL is
    # released", 1 CI run): nothing is open yet that needs closing, so flush and leave at once.
    except (KeyboardInterrupt, ImportError):
        if not _interrupts:
            raise
        print("trainer: interrupted", file=sys.stderr)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    finally:  # the command is over and the process ending: a Ctrl-C now would only turn its status into -2
        signal.signal(signal.SIGINT, signal.SIG_IGN)


if __name__ == "__main__":
    sys.exit(main())
