"""The exploring loops' episode returns of a fleet bag (trainer bags' learning curve column
train_return_recent): each loop's episodes summed on their own, though every loop numbers its
episodes from 0 and the polls of a growing bag interleave them."""

from __future__ import annotations

import numpy as np
import pytest

from ddpg_ros.bags import BagIngestor, BagWriter
from helpers.bags_support import Episode, make_loop, reward_value
from trainer.bags_data import EpisodeReturns


def _returns(episodes: list[Episode], loop: int) -> list[float]:
    """The return of each ended episode, as its transitions carry it: the rewards of steps 1..length."""
    return [sum(float(np.float32(reward_value(e, t, loop))) for t in range(1, ep.length + 1))
            for e, ep in enumerate(episodes) if ep.end != "open"]


def test_two_loops_with_the_same_episode_numbers_get_their_own_returns(tmp_path):
    """/robot1 and /robot2 both record episodes 0, 1, 2 at the same times (rewards about -1000
    apart per step), written in 1 KiB chunks and polled every 7 messages: the completed returns
    are each loop's own episodes, once each (summed by episode number alone, loop 1's and loop
    2's episode 0 make one return of both)."""
    robot1_episodes = [Episode(5, "truncated"), Episode(3, "terminated"), Episode(6, "open")]
    robot2_episodes = [Episode(4, "terminated"), Episode(7, "truncated"), Episode(2, "truncated")]
    robot1 = make_loop(robot1_episodes, namespace="/robot1", loop_index=1)
    robot2 = make_loop(robot2_episodes, namespace="/robot2", loop_index=2)
    messages = sorted(robot1.messages + robot2.messages, key=lambda m: m[3])
    bag = tmp_path / "fleet"
    writer = BagWriter(bag, chunk_size=1024, chunk_interval_s=None)
    ingestor, returns = BagIngestor([bag]), EpisodeReturns()
    polls_with_both = 0
    for i, (topic, type_name, data, stamp) in enumerate(messages):
        writer.write(topic, type_name, data, stamp)
        if i % 7 == 0:
            new = ingestor.poll()
            returns.add(new)
            polls_with_both += len(set(new.stream.tolist())) == 2
    writer.close()
    returns.add(ingestor.close())

    assert polls_with_both >= 2  # the loops' episodes did come in the same polls
    expected = _returns(robot1_episodes, 1) + _returns(robot2_episodes, 2)
    assert sorted(returns.completed) == pytest.approx(sorted(expected), rel=1e-6)
    assert len(returns.completed) == 5
    # The losses line's `exploring return /robot1 R1 /robot2 R2`: each loop's own mean.
    loops = [info.namespace for info in ingestor.stats.streams.values()]
    assert returns.recent_by_loop(loops) == pytest.approx(
        {"/robot1": np.mean(_returns(robot1_episodes, 1)), "/robot2": np.mean(_returns(robot2_episodes, 2))}, rel=1e-6)
