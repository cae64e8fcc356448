"""The rclpy-free parts of the loop: the action gate, statistics, launcher parsing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ddpg_ros.ros.launch_description import LaunchError, apply_overrides, parse_description
from ddpg_ros.ros.stats import Samples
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


def test_samples_keep_a_bounded_window_and_the_true_max():
    s = Samples(capacity=100)
    for v in range(1000):
        s.add(float(v))
    summary = s.summary()
    assert summary["count"] == 1000 and summary["max"] == 999.0
    assert 900 <= summary["p50"] <= 999  # percentiles of the most recent window
    assert Samples().summary() == {"count": 0}


def test_launch_description_and_overrides():
    specs = parse_description({"nodes": [{"executable": "sim_node", "parameters": {"env_id": "Pendulum-v1"}},
                                         {"executable": "policy_node"}]})
    apply_overrides(specs, ["sim_node.rate_hz=100.0", "sim_node.publish_clock=true", "policy_node.seed=3"], "/r1")
    assert specs[0].parameters == {"env_id": "Pendulum-v1", "rate_hz": 100.0, "publish_clock": True}
    assert specs[1].parameters == {"seed": 3}
    assert {s.namespace for s in specs} == {"/r1"}
    with pytest.raises(LaunchError, match="non-empty list"):
        parse_description({"nodes": []})
    with pytest.raises(LaunchError, match="unknown keys"):
        parse_description({"nodes": [{"executable": "x", "params": {}}]})
    with pytest.raises(LaunchError, match="share a name"):
        parse_description({"nodes": [{"executable": "x"}, {"executable": "x"}]})
