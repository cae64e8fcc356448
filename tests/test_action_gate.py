"""sim_node.action_gate: which answers the sim takes for the current step, and their values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_node import action_gate as g
from sim_node.action_gate import ActionGate


@pytest.fixture
def gate():
    return ActionGate(np.array([-1.0, -2.0]), np.array([1.0, 0.5]))


def test_gate_matches_answers_to_the_current_observation(gate):
    current, previous = (3, 10, 1000), (3, 9, 900)
    assert gate.classify_target((3, 10, 1000), current, previous) is None
    assert gate.classify_target((3, 9, 900), current, previous) == g.LATE
    assert gate.classify_target((3, 5, 500), current, previous) == g.STALE
    assert gate.classify_target((2, 50, 999), current, previous) == g.STALE
    assert gate.classify_target((3, 11, 1100), current, previous) == g.UNKNOWN_STEP
    assert gate.classify_target((4, 0, 1100), current, previous) == g.UNKNOWN_STEP
    assert gate.classify_target((3, 10, 1001), current, previous) == g.STAMP_MISMATCH


def test_gate_rejects_or_clamps_values(gate):
    assert gate.accept([0.5])[1] == g.WRONG_LENGTH
    assert gate.accept([0.0, 0.0, 0.0])[1] == g.WRONG_LENGTH
    assert gate.accept([math.nan, 0.0]) == (None, g.NON_FINITE)
    assert gate.accept([0.0, -math.inf]) == (None, g.NON_FINITE)
    action, reason = gate.accept([3.0, -5.0])
    assert reason == g.CLAMPED and action.tolist() == [1.0, -2.0]
    action, reason = gate.accept([0.25, 0.25])
    assert reason is None and action.tolist() == [0.25, 0.25]


def test_zero_fallback_lies_inside_the_bounds():
    assert ActionGate(np.array([-1.0, 0.5]), np.array([1.0, 2.0])).zero().tolist() == [0.0, 0.5]
