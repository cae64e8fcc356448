"""ddpg_ros.ros.stats: the latency and compute-time samples the nodes report."""

from __future__ import annotations

from ddpg_ros.ros.stats import Samples


def test_samples_keep_a_bounded_window_and_the_true_max():
    s = Samples(capacity=100)
    for v in range(1000):
        s.add(float(v))
    summary = s.summary()
    assert summary["count"] == 1000 and summary["max"] == 999.0
    assert 900 <= summary["p50"] <= 999  # percentiles of the most recent window
    assert Samples().summary() == {"count": 0}
