"""ddpg_ros.ros.reason_log: a rejected input's reason is logged at once, then with a gap that
doubles from one second to a minute while it lasts, each reason on its own; a reason quiet for a
minute starts again at one second. Before, a lasting fault (a sim whose env differs from the
actor's) was an ERROR line every second for as long as it ran."""

from __future__ import annotations

from ddpg_ros.ros.reason_log import ReasonLog


def logged_at(log: ReasonLog, reason: str, times) -> list[tuple[float, int]]:
    """(time, how many went unlogged before it) of each line `reason` gets at `times`."""
    return [(t, more) for t in times if (more := log.due(reason, t)) is not None]


def test_a_lasting_reason_is_logged_with_a_gap_that_doubles_to_a_minute():
    ticks = [i / 100 for i in range(100 * 400)]  # 100 Hz for 400 s, every input refused
    lines = logged_at(ReasonLog(), "wrong_size", ticks)
    times = [t for t, _ in lines]
    assert times[:8] == [0.0, 1.0, 3.0, 7.0, 15.0, 31.0, 63.0, 123.0]
    assert [round(b - a, 2) for a, b in zip(times[7:], times[8:])] == [60.0] * (len(times) - 8)
    # Every refusal up to the last line is in a line's count.
    assert lines[1][1] == 99 and sum(more for _, more in lines) + len(lines) == ticks.index(times[-1]) + 1
    assert len(lines) == 12  # where one a second was 400


def test_reasons_are_apart_and_one_quiet_for_a_minute_starts_again_at_a_second():
    log = ReasonLog()
    assert logged_at(log, "too_old", [0.0, 0.5, 1.0, 2.0, 3.0]) == [(0.0, 0), (1.0, 1), (3.0, 1)]
    assert logged_at(log, "non_finite", [2.5, 2.6]) == [(2.5, 0)]  # its own first line, at once
    assert logged_at(log, "too_old", [3.5, 7.0]) == [(7.0, 1)]     # the widened gap: 4 s after 3.0
    assert logged_at(log, "too_old", [100.0, 100.5, 101.0]) == [(100.0, 0), (101.0, 1)]  # quiet 93 s: anew
