"""`trainer` (the console script) and `python -m trainer`: a Ctrl-C while torch and the commands
import (about 3 s) is one line and exit 130, the status of a Ctrl-C later in a run; from there
on, a Ctrl-C is the run's own to handle (its stop summary, then 130)."""

import os
import signal
import sys

from ddpg_ros.ros.node_start import stop_quietly_while_starting

_interrupts: list[int] = []


def _raise_interrupt(signum: int, frame) -> None:
    """Python's own handler, remembering that it ran."""
    _interrupts.append(signum)
    raise KeyboardInterrupt


def main() -> int:
    stop_quietly_while_starting("trainer", (signal.SIGINT,), status=130)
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
        os._exit(130)
    finally:  # the command is over and the process ending: a Ctrl-C now would only turn its status into -2
        signal.signal(signal.SIGINT, signal.SIG_IGN)


if __name__ == "__main__":
    sys.exit(main())
