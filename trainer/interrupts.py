"""A Ctrl-C taken where a training loop can stop cleanly, not wherever it lands."""

from __future__ import annotations

import contextlib
import signal
import threading

# A run's exit status after a Ctrl-C (128 + SIGINT, a shell's), unless --stop-status says another.
INTERRUPTED = 130


def is_exit_status(text: str) -> bool:
    """Whether --stop-status's `text` is an exit status, 0 to 255 (read by argparse, and before it
    by trainer/__main__.py, which must not wait for the options' imports)."""
    return text.isdigit() and int(text) < 256


@contextlib.contextmanager
def interrupts_deferred():
    """A Ctrl-C (SIGINT) during the block is raised as KeyboardInterrupt once the block has
    finished. Raised where it lands, it can be lost or leave things half done: inside a weakref
    callback run by the garbage collector, Python prints 'Exception ignored' and goes on (a
    `trainer gym` interrupted as it saved its checkpoint trained on for 60 s, 5 runs of 5); in the
    middle of a bag read it leaves the ingestor half-updated, and the final read after it never
    finished. Off the main thread, where no handler can be set, the block runs as it is."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught:
        if callable(previous):  # the handler the block stood in for says what a Ctrl-C is now
            previous(signal.SIGINT, None)  # (trainer/__main__.py's: only the first one stops the run)
        else:
            raise KeyboardInterrupt
