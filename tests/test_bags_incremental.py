"""BagIngestor: polling a bag while it is written gives each transition exactly once."""

from __future__ import annotations

from helpers.bags_support import Episode, make_loop
from ddpg_ros.bags import BagIngestor, BagWriter, Transitions, load_transitions


def test_polls_while_writing_and_splitting_give_each_transition_once(tmp_path):
    loop = make_loop([Episode(60, "truncated"), Episode(45, "terminated"), Episode(80, "truncated"), Episode(30, "open")])
    bag = tmp_path / "live"
    writer = BagWriter(bag, chunk_size=1024, max_file_size=6000, chunk_interval_s=None)
    ingestor = BagIngestor([bag])
    parts = []
    polls_with_data = 0
    for i, (topic, type_name, data, stamp) in enumerate(loop.messages):
        writer.write(topic, type_name, data, stamp)
        if i % 37 == 0:
            if i % 74 == 0:
                writer.flush()  # a chunk closed mid-episode, as the recorder's timer does
            new = ingestor.poll()
            polls_with_data += len(new) > 0
            parts.append(new)
    writer.close()
    parts.append(ingestor.poll())
    parts.append(ingestor.close())
    got = Transitions.concatenate(parts)
    pairs = list(zip(got.episode.tolist(), got.step.tolist()))
    assert sorted(pairs) == sorted(loop.expected)  # none lost, none twice
    assert polls_with_data > 5  # data arrived while the bag was still being written
    assert len(list(bag.glob("*.mcap"))) >= 3
    assert not ingestor.stats.problems, ingestor.stats.problems
    # The same totals as a one-shot read of the finished bag.
    once, stats = load_transitions([bag])
    assert len(once) == len(got)
    assert stats.join.open_episode_tails == ingestor.stats.join.open_episode_tails == 1
    assert ingestor.stats.join.dropped_observations == 0
    assert ingestor.stats.join.observations_without_action == 0


def test_poll_on_an_empty_directory_then_a_new_bag(tmp_path):
    ingestor = BagIngestor([tmp_path])
    assert len(ingestor.poll()) == 0
    loop = make_loop([Episode(10, "terminated")])
    with BagWriter(tmp_path / "sub") as writer:
        for topic, type_name, data, stamp in loop.messages:
            writer.write(topic, type_name, data, stamp)
    # A watched folder of bag directories picks up a bag that appears in it.
    assert len(ingestor.poll()) == 10
    assert len(ingestor.poll()) == 0
    assert len(ingestor.close()) == 0
