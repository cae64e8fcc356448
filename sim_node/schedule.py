"""When sim_node's loop ticks, and what it may do until then (no rclpy).

realtime: a tick every period. No valid answer by the tick is a deadline miss; a tick that
    runs past the next one skips ahead (an overrun) rather than burst.
lockstep: a tick as soon as the current step is settled (answered, terminal, or a reset asked
    for), or action_timeout after the last tick.

Both answer the same three questions for the loop: is a tick due now, what follows a tick,
and, when none is due, when to wake and whether this is slack time (time in which services,
diagnostics and garbage collection may run without delaying the answer or the tick).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from ddpg_ros.errors import ConfigError
from sim_node.statistics import LoopStatistics

# Time step of envs without env.dt (MountainCarContinuous) when no rate_hz is given.
DEFAULT_DT = 0.02


@dataclass(frozen=True)
class LoopTiming:
    rate_hz: float    # the loop's rate: the rate_hz parameter, or 1/env.dt where it is 0
    period: float
    sim_dt_ns: int    # simulated time per step: env.dt, or the period where the env has none


def loop_timing(params, dt: float | None) -> LoopTiming:
    """The timing `params` (SimParameters) give an env of time step `dt` (None: none); ConfigError
    where the env has none and realtime needs one (lockstep only names a time step with it)."""
    if params.rate_hz > 0:
        rate_hz = float(params.rate_hz)
    elif dt is not None:
        rate_hz = 1.0 / dt
    elif params.mode == "realtime":
        raise ConfigError(f"{params.env_id} has no env.dt to take the rate from; set rate_hz")
    else:
        rate_hz = 1.0 / DEFAULT_DT
    period = 1.0 / rate_hz
    return LoopTiming(rate_hz, period, int(round((period if dt is None else dt) * 1e9)))


class RealtimeSchedule:
    def __init__(self, period: float, clock: Callable[[], float], stats: LoopStatistics):
        self.period = period
        self.clock = clock     # monotonic seconds
        self.stats = stats
        self.first_tick: float | None = None
        self.last_tick: float | None = None
        self.next_tick = math.inf

    def start(self, now: float) -> None:
        self.first_tick = now
        self.next_tick = now + self.period

    def retime(self, period: float, params) -> None:
        """A live change: a new period puts the next tick one new period after the last."""
        if period != self.period:
            self.period = period
            if self.last_tick is not None:
                self.next_tick = self.last_tick + period

    def due(self, now: float, settled: bool) -> bool:
        return now >= self.next_tick

    def ticked(self, now: float) -> None:
        """After the tick that was due at `now`: the next one, skipping ahead after an overrun."""
        self.stats.tick_lateness.add(now - self.next_tick)
        self.last_tick = self.next_tick
        self.next_tick += self.period
        if self.clock() > self.next_tick:
            # This tick ran past the next one: skip ahead rather than burst.
            self.stats.overruns += 1
            behind = math.ceil((self.clock() - self.next_tick) / self.period)
            self.next_tick += behind * self.period

    def wake(self, now: float, settled: bool, published_at: float) -> tuple[float, bool]:
        """(when to wake, whether this is slack time) while no tick is due.

        Slack: the current step is settled (or will not be before the tick), or half a period
        has gone by without an answer. Until then only an answer wakes the loop, or the
        half-period mark: without it, a sim whose policy is gone (or was never there) would
        sleep from tick to tick and never publish diagnostics or serve services."""
        half_period_mark = published_at + 0.5 * self.period
        if not settled and now < half_period_mark:
            return min(self.next_tick, half_period_mark), False
        return self.next_tick, self.next_tick - now > 0.1 * self.period


class LockstepSchedule:
    def __init__(self, params, clock: Callable[[], float]):
        self.params = params   # SimParameters: action_timeout is live
        self.clock = clock
        self.first_tick: float | None = None
        self.last_tick: float | None = None
        self.deadline = math.inf

    def start(self, now: float) -> None:
        self.first_tick = now
        self.deadline = now + self.params.action_timeout

    def retime(self, period: float, params) -> None:
        """A live change: a new action_timeout holds from the next tick's deadline on."""
        self.params = params

    def due(self, now: float, settled: bool) -> bool:
        return settled or now >= self.deadline

    def ticked(self, now: float) -> None:
        self.last_tick = self.clock()
        self.deadline = self.last_tick + self.params.action_timeout

    def wake(self, now: float, settled: bool, published_at: float) -> tuple[float, bool]:
        return self.deadline, True  # the policy is computing; nothing of ours is on its path
