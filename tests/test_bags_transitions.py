"""Transitions from bags: values, episode boundaries, drops, namespaces, and bags by other writers."""

from __future__ import annotations

import numpy as np
import pytest

from helpers.bags_support import (
    ACT,
    ACT_DIM,
    OBS,
    OBS_DIM,
    Episode,
    act_cdr,
    act_value,
    make_loop,
    obs_cdr,
    obs_value,
    reward_value,
    write_loop,
)
from ddpg_ros.bags import BagWriter, load_transitions


def _pairs(transitions) -> list[tuple[int, int]]:
    return list(zip(transitions.episode.tolist(), transitions.step.tolist()))


def _check_values(transitions) -> None:
    for i, (e, t) in enumerate(_pairs(transitions)):
        np.testing.assert_array_equal(transitions.obs[i], obs_value(e, t))
        np.testing.assert_array_equal(transitions.next_obs[i], obs_value(e, t + 1))
        np.testing.assert_array_equal(transitions.actions[i], act_value(e, t))
        assert transitions.rewards[i] == np.float32(reward_value(e, t + 1))


def test_episode_boundaries_terminated_truncated_and_reset(tmp_path):
    episodes = [Episode(4, "terminated"), Episode(3, "truncated"), Episode(2, "terminated"), Episode(3, "open")]
    loop = make_loop(episodes)
    with BagWriter(tmp_path / "b") as writer:
        write_loop(writer, loop)
    transitions, stats = load_transitions([tmp_path / "b"])
    assert _pairs(transitions) == loop.expected
    assert len(transitions) == 4 + 3 + 2 + 3
    _check_values(transitions)
    # No transition spans an episode boundary: every next_obs belongs to the same episode.
    assert all(t + 1 <= episodes[e].length for e, t in _pairs(transitions))
    by_key = dict(zip(_pairs(transitions), range(len(transitions))))
    # terminated only on the last transition of the terminated episodes; truncation kept apart.
    assert transitions.terminated.tolist() == [(e, t) in {(0, 3), (2, 1)} for e, t in _pairs(transitions)]
    assert transitions.next_truncated[by_key[(1, 2)]] and not transitions.terminated[by_key[(1, 2)]]
    assert transitions.next_truncated.sum() == 1
    # Step 0 of each episode is a reset: its own reward (0) is never used as a transition's reward.
    assert all(r != 0.0 for r in transitions.rewards)
    obs, actions, rewards, next_obs, terminated = transitions.replay_arrays()
    assert terminated.dtype == np.float32 and terminated.sum() == 2 and obs.shape == (12, 3) and actions.shape == (12, 2)
    assert stats.join.episodes_terminated == 2 and stats.join.episodes_truncated == 1
    assert stats.join.open_episode_tails == 1
    assert stats.join.dropped_observations == 0 and stats.join.observations_without_action == 0


def test_drops_break_no_transition_across_the_gap_and_are_counted(tmp_path):
    drop_obs = {(0, 3), (1, 5), (1, 6)}
    drop_act = {(0, 7), (1, 1)}
    loop = make_loop([Episode(10, "truncated"), Episode(10, "terminated")], drop_obs=drop_obs, drop_act=drop_act)
    with BagWriter(tmp_path / "b") as writer:
        write_loop(writer, loop)
    transitions, stats = load_transitions([tmp_path / "b"])
    pairs = _pairs(transitions)
    assert pairs == loop.expected
    _check_values(transitions)
    for e, t in pairs:  # neither end of a transition is a dropped observation, nor its action
        assert (e, t) not in drop_obs and (e, t + 1) not in drop_obs and (e, t) not in drop_act
    assert stats.join.dropped_observations == 3
    assert stats.join.observations_without_action == 2
    assert stats.join.actions_without_observation == 3  # the actions answering the dropped observations
    # 20 steps; obs (0,3) breaks 2 transitions, obs (1,5),(1,6) break 3, each dropped action 1.
    assert stats.join.transitions == len(loop.expected) == 20 - 2 - 3 - 2


def test_steps_the_sims_fallback_drove_make_no_transition_and_are_counted(tmp_path):
    """A deadline miss: the sim applied hold/zero, so the answer recorded for that step, late
    or missing, is not what led to the next observation."""
    # Observations the fallback led to: (0, 4) after a late answer to (0, 3), which is in the
    # bag; (0, 5) and (1, 2) after no answer to (0, 4) and (1, 1).
    fallback = {(0, 4), (0, 5), (1, 2)}
    loop = make_loop([Episode(8, "truncated"), Episode(6, "terminated")], drop_act={(0, 4), (1, 1)}, fallback=fallback)
    with BagWriter(tmp_path / "b") as writer:
        write_loop(writer, loop)
    transitions, stats = load_transitions([tmp_path / "b"])
    assert _pairs(transitions) == loop.expected
    _check_values(transitions)
    assert not {(e, t + 1) for e, t in _pairs(transitions)} & fallback
    assert stats.join.fallback_steps == 3
    assert stats.join.observations_without_action == 0  # (0, 4) and (1, 1) led to fallback steps
    assert stats.join.transitions == 8 + 6 - 3
    assert "3 steps the sim's fallback drove" in stats.summary()


def test_older_schema_without_the_fallback_flag_still_decodes(tmp_path):
    from helpers.bags_support import MSGS_DIR

    text = (MSGS_DIR / "Observation.msg").read_text()
    older = text[: text.index("# True when no valid answer")]
    assert "fallback_action" not in older
    _write_with_observation_schema(tmp_path / "b", older, 3)
    transitions, stats = load_transitions([tmp_path / "b"])
    assert _pairs(transitions) == [(0, 0), (0, 1), (0, 2)]
    _check_values(transitions)
    assert stats.join.fallback_steps == 0 and stats.malformed_messages == 0


def test_namespaces_are_separate_loops(tmp_path):
    a = make_loop([Episode(5, "truncated")], namespace="/robot1")
    b = make_loop([Episode(7, "terminated")], namespace="/robot2/sim")
    merged = sorted(a.messages + b.messages, key=lambda m: m[3])
    with BagWriter(tmp_path / "b") as writer:
        for topic, type_name, data, stamp in merged:
            writer.write(topic, type_name, data, stamp)
    transitions, stats = load_transitions([tmp_path / "b"])
    assert len(transitions) == 12
    assert {info.namespace for info in stats.streams.values()} == {"/robot1", "/robot2/sim"}
    assert stats.join.duplicate_observations == 0  # same (episode, step) keys in both, never mixed
    assert all(info.env_id == "Synthetic-v0" for info in stats.streams.values())


def test_duplicates_keep_the_first_and_are_counted(tmp_path):
    """A second observation (0, 2) with other values, a second before the first in log time:
    the one recorded first wins (a recorder replaying a late copy must not rewrite history)."""
    loop = make_loop([Episode(4, "truncated")])
    first_obs = [i for i, m in enumerate(loop.messages) if m[0] == "/observation"][2]
    impostor = obs_cdr(0, 2, values=np.full(OBS_DIM, -7.0, dtype=np.float32))
    with BagWriter(tmp_path / "b") as writer:
        write_loop(writer, loop)
        writer.write("/observation", OBS, impostor, loop.messages[first_obs][3] + 10**9)
    transitions, stats = load_transitions([tmp_path / "b"])
    assert _pairs(transitions) == loop.expected
    _check_values(transitions)  # obs (0, 2) is the first one's values everywhere it appears
    assert stats.join.duplicate_observations == 1 and stats.join.duplicate_actions == 0


def test_vectors_of_another_length_than_the_stream_are_skipped_and_counted(tmp_path):
    """Observation (0, 3) with 4 values in a 3-value stream, and action (0, 6) with 3 in a
    2-value one: each is dropped as malformed, and no transition crosses it."""
    loop = make_loop([Episode(10, "truncated")])
    odd = {("/observation", 3): obs_cdr(0, 3, dim=OBS_DIM + 1), ("/action", 6): act_cdr(0, 6, dim=ACT_DIM + 1)}
    steps = {"/observation": -1, "/action": -1}
    with BagWriter(tmp_path / "b") as writer:
        for topic, type_name, data, stamp in loop.messages:
            steps[topic] += 1
            writer.write(topic, type_name, odd.get((topic, steps[topic]), data), stamp)
    transitions, stats = load_transitions([tmp_path / "b"])
    assert stats.malformed_messages == 2, stats.summary()
    assert _pairs(transitions) == [k for k in loop.expected if k not in {(0, 2), (0, 3), (0, 6)}]
    _check_values(transitions)
    assert all(len(row) == OBS_DIM for row in transitions.obs)


def test_rosbags_writer_bag_is_read(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer

    from helpers.bags_support import typestore

    loop = make_loop([Episode(20, "terminated"), Episode(15, "truncated")], namespace="/sim")
    store = typestore()
    with Writer(tmp_path / "foreign", version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connections = {
            topic: writer.add_connection(topic, type_name, typestore=store)
            for topic, type_name in {(m[0], m[1]) for m in loop.messages}
        }
        for topic, _, data, stamp in loop.messages:
            writer.write(connections[topic], stamp, data)
    transitions, stats = load_transitions([tmp_path / "foreign"])
    assert _pairs(transitions) == loop.expected
    _check_values(transitions)
    assert not stats.problems


def test_mcap_ros2_writer_bare_file_is_read(tmp_path):
    from mcap_ros2.writer import Writer

    from ddpg_ros.bags.msgdef import full_definition_text

    episodes = [Episode(12, "truncated"), Episode(6, "terminated")]
    path = tmp_path / "plain.mcap"
    expected = []
    with open(path, "wb") as f:
        writer = Writer(f, chunk_size=512)
        obs_schema = writer.register_msgdef(OBS, full_definition_text(OBS))
        act_schema = writer.register_msgdef(ACT, full_definition_text(ACT))
        now = 1
        for e, ep in enumerate(episodes):
            for t in range(ep.length + 1):
                last = t == ep.length
                header = {"stamp": {"sec": 0, "nanosec": t}, "frame_id": "x"}
                writer.write_message("/observation", obs_schema, {
                    "header": header, "episode": e, "step": t, "observation": obs_value(e, t).tolist(),
                    "reward": reward_value(e, t), "terminated": last and ep.end == "terminated",
                    "truncated": last and ep.end == "truncated"}, log_time=now)
                now += 1
                if not last:
                    writer.write_message("/action", act_schema, {
                        "header": header, "episode": e, "step": t, "action": act_value(e, t).tolist(),
                        "policy_version": 1, "exploratory": False}, log_time=now)
                    expected.append((e, t))
                    now += 1
        writer.finish()
    transitions, stats = load_transitions([path])
    assert _pairs(transitions) == expected
    _check_values(transitions)
    assert stats.chunks_read > 3


def _write_with_observation_schema(path, text: str, steps: int, **fields) -> None:
    """A bag of one truncated episode of `steps` transitions whose observations are written
    with the Observation definition `text` (rosbags' serializer) and embed that schema."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from helpers.bags_support import act_cdr

    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(text, OBS))
    Obs, Header, Time = store.types[OBS], store.types["std_msgs/msg/Header"], store.types["builtin_interfaces/msg/Time"]
    msgdef, _ = store.generate_msgdef(OBS, ros_version=2)
    with BagWriter(path) as writer:
        writer.add_topic("/observation", OBS, definition_text=msgdef)
        for t in range(steps + 1):
            msg = Obs(header=Header(stamp=Time(sec=0, nanosec=t), frame_id="abc"), episode=0, step=t,
                      observation=obs_value(0, t), reward=np.float32(reward_value(0, t)), terminated=False,
                      truncated=t == steps, **fields)
            writer.write("/observation", OBS, bytes(store.serialize_cdr(msg, OBS)), t * 10)
            if t < steps:
                writer.write("/action", ACT, act_cdr(0, t), t * 10 + 5)


def test_schema_with_an_extra_field_still_decodes(tmp_path):
    """Decoding follows the embedded schema, not a layout baked into the reader."""
    from helpers.bags_support import MSGS_DIR

    text = (MSGS_DIR / "Observation.msg").read_text().replace("float32 reward", "float64 extra\nfloat32 reward")
    _write_with_observation_schema(tmp_path / "b", text, 5, extra=1.5, fallback_action=False)
    transitions, _ = load_transitions([tmp_path / "b"])
    assert len(transitions) == 5
    _check_values(transitions)


@pytest.mark.parametrize("little_endian", [True, False])
def test_big_and_little_endian_cdr(tmp_path, little_endian):
    from helpers.bags_support import typestore

    store = typestore()
    Obs, Act = store.types[OBS], store.types[ACT]
    Header, Time = store.types["std_msgs/msg/Header"], store.types["builtin_interfaces/msg/Time"]
    with BagWriter(tmp_path / "b") as writer:
        for t in range(4):
            header = Header(stamp=Time(sec=1, nanosec=t), frame_id="f" * t)  # varying string lengths
            obs = Obs(header=header, episode=0, step=t, observation=obs_value(0, t), reward=np.float32(reward_value(0, t)),
                      terminated=t == 3, truncated=False, fallback_action=False)
            writer.write("/observation", OBS, bytes(store.serialize_cdr(obs, OBS, little_endian=little_endian)), t)
            act = Act(header=header, episode=0, step=t, action=act_value(0, t), policy_version=3, exploratory=False)
            writer.write("/action", ACT, bytes(store.serialize_cdr(act, ACT, little_endian=little_endian)), t)
    transitions, stats = load_transitions([tmp_path / "b"])
    assert _pairs(transitions) == [(0, 0), (0, 1), (0, 2)]
    _check_values(transitions)
    assert transitions.terminated.tolist() == [False, False, True]
    assert transitions.policy_version.tolist() == [3, 3, 3]
    assert stats.malformed_messages == 0
