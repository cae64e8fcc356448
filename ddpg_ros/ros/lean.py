"""The loop's hot path without the executor: a lean wait set, and garbage collection kept
off the hot path.

rclpy's SingleThreadedExecutor rebuilds a wait set from every entity of the node on each
spin_once (a Jazzy node has ~10 of its own: parameter services, the type description
service, ...), wraps each callback in a Task and a coroutine, and costs a few hundred
microseconds of Python per message: on a loaded 2-core machine that is time in which the
scheduler can take the core away. `LeanWait` waits on the few subscriptions of the hot
path only and calls their handlers directly; the nodes still spin their executor, but only
in slack time (right after a tick or an answer), for services, timers and parameters.

Python's cyclic garbage collector runs whenever allocations pass a threshold, that is, at
an arbitrary point of the hot path, and a full collection walks every object (torch
alone creates hundreds of thousands): tens of milliseconds. `GcControl` freezes what
exists after start-up (never scanned again), disables the automatic collector and
collects young objects explicitly in slack time.
"""

from __future__ import annotations

import gc
import time

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy


class LeanWait:
    """Waits on a few subscriptions and calls `handler(msg)` for each message taken.

    The subscriptions belong to a node as usual (so its executor may also take their
    messages in slack time; the handler is the same either way).
    """

    def __init__(self, context, subscriptions: list):
        self.context = context
        self.subs = list(subscriptions)
        self.wait_set = _rclpy.WaitSet(len(self.subs), 0, 0, 0, 0, 0, context.handle)

    def wait(self, timeout_s: float) -> int:
        """Wait up to `timeout_s` (>= 0) for a message; handle every one ready. Returns how many."""
        ws = self.wait_set
        ws.clear_entities()
        for sub in self.subs:
            ws.add_subscription(sub.handle)
        ws.wait(max(0, int(timeout_s * 1e9)))
        ready = ws.get_ready_entities("subscription")
        handled = 0
        if ready:
            for sub in self.subs:
                if sub.handle.pointer in ready:
                    handled += self.take(sub)
        return handled

    @staticmethod
    def take(sub) -> int:
        """Take and handle every message waiting in `sub`'s queue."""
        n = 0
        while True:
            msg_info = sub.handle.take_message(sub.msg_type, sub.raw)
            if msg_info is None:
                return n
            sub.callback(msg_info[0])
            n += 1


class GcControl:
    """Garbage collection only when the caller says there is slack.

    `start()` after start-up: collect, freeze the survivors, disable automatic collection.
    `slack()` in slack time: a young-generation collection every `period_s`, a full one
    every `full_period_s` (cheap once start-up objects are frozen). `stop()` restores.
    """

    def __init__(self, enabled: bool = True, period_s: float = 0.5, full_period_s: float = 30.0):
        self.enabled = enabled
        self.period_s = period_s
        self.full_period_s = full_period_s
        self.collections = 0
        self.max_collect_s = 0.0
        self._next = self._next_full = 0.0
        self._was_enabled = gc.isenabled()

    def start(self) -> None:
        if not self.enabled:
            return
        gc.collect()
        gc.freeze()
        gc.disable()
        now = time.monotonic()
        self._next = now + self.period_s
        self._next_full = now + self.full_period_s

    def slack(self, now: float) -> None:
        if not self.enabled or now < self._next:
            return
        t0 = time.perf_counter()
        if now >= self._next_full:
            gc.collect()
            self._next_full = now + self.full_period_s
        else:
            gc.collect(1)
        self.max_collect_s = max(self.max_collect_s, time.perf_counter() - t0)
        self.collections += 1
        self._next = now + self.period_s

    def stop(self) -> None:
        if self.enabled and self._was_enabled:
            gc.enable()
