"""`trainer` (the console script) and `python -m trainer`: a Ctrl-C while torch and the commands
import (about 3 s) is one line and exit 130, the status of a Ctrl-C later in a run; from there
on, a Ctrl-C is the run's own to handle (its stop summary, then 130)."""

import signal
import sys

from ddpg_ros.ros.node_start import stop_quietly_while_starting


def main() -> int:
    stop_quietly_while_starting("trainer", (signal.SIGINT,), status=130)
    from trainer.cli import main as cli_main

    signal.signal(signal.SIGINT, signal.default_int_handler)
    return cli_main()


if __name__ == "__main__":
    sys.exit(main())
