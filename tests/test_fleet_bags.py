"""Many loops into one bag and one learner (issue 23): one recorder of two loops (namespaces:=
['/robot1', '/robot2']), each loop's observations joined with its own actions only although
both count episodes and steps from (0, 0), `trainer bags` on what they recorded, one line per
loop, and a robot killed mid-run while the other loop and the recorder go on."""

from __future__ import annotations

import re
import time
from collections import Counter

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray

from ddpg_ros.bags import BagIngestor, BagWriter, Transitions, load_transitions, loop_summaries
from helpers.bags_support import ACT_DIM, OBS_DIM, Episode, act_value, loop_of, make_loop, obs_value, reward_value
from helpers.recording_support import joinable_steps, read_with_mcap, start_recording, stop_recording

pytestmark = pytest.mark.timeout(300)

FLEET = ["/robot1", "/robot2"]
SMALL = ["--threads", "1", "--no-progress"]


def _made_by(transitions: Transitions, i: int, observations: dict, actions: dict) -> bool:
    """Whether transition i is observation (e, t), its answer and observation (e, t + 1) of the
    loop whose messages (by (episode, step)) these are."""
    e, t = int(transitions.episode[i]), int(transitions.step[i])
    obs, nxt, act = observations.get((e, t)), observations.get((e, t + 1)), actions.get((e, t))
    return (obs is not None and nxt is not None and act is not None
            and np.array_equal(np.float32(obs.observation), transitions.obs[i])
            and np.array_equal(np.float32(nxt.observation), transitions.next_obs[i])
            and np.float32(nxt.reward) == transitions.rewards[i]
            and np.array_equal(np.float32(act.action), transitions.actions[i]))


def own_transitions(transitions: Transitions, messages: dict) -> Counter:
    """Transitions per loop, each checked to be one loop's own: its state, action, reward and
    next state are that loop's consecutive observations and its answer, as the independent
    reader read them. A transition that mixes the loops is no loop's, and fails."""
    observations = {ns: {(m.episode, m.step): m for _, m in messages[f"{ns}/observation"]} for ns in FLEET}
    actions = {ns: {(m.episode, m.step): m for _, m in messages[f"{ns}/action"]} for ns in FLEET}
    assert (0, 0) in observations[FLEET[0]] and (0, 0) in observations[FLEET[1]]  # the keys collide
    # ... and the values do not (other seeds), so a transition tells whose it is.
    assert not np.array_equal(observations[FLEET[0]][0, 0].observation, observations[FLEET[1]][0, 0].observation)
    counts: Counter = Counter()
    for i in range(len(transitions)):
        owners = [ns for ns in FLEET if _made_by(transitions, i, observations[ns], actions[ns])]
        assert len(owners) == 1, (f"transition {i} (episode {transitions.episode[i]}, step {transitions.step[i]}) "
                                  f"is the own of {owners or 'no loop'}")
        counts[owners[0]] += 1
    return counts


def steps_an_answer_drove(sim: dict) -> int:
    """A sim's steps (its stats file) that its policy's answer drove, not the fallback: each one,
    recorded whole, is a transition of the loop, however many the machine's load made miss."""
    return sim["steps"] - sim["deadline_misses"] - sim["dropped"]


def loop_lines(stdout: str) -> dict[str, int]:
    """`trainer bags`'s per-loop lines: namespace -> transitions."""
    return {ns: int(n) for ns, n in re.findall(r"^trainer: loop (\S+): (\d+) transitions;", stdout, re.M)}


def test_two_recorded_loops_are_joined_each_alone_and_trained_on(tmp_path, ros, trainer):
    """Two sim_node + policy_node pairs (seeds 1 and 2, 500 and 400 steps), one recorder of both."""
    recording = start_recording(ros, tmp_path, FLEET, [1, 2], [500, 400], max_episode_steps=100,
                                exploration="gaussian", sigma=0.3, recorder_params={"namespaces": FLEET})
    recorder_exit, recorder_log = stop_recording(recording)
    assert recorder_exit == 0, recorder_log
    messages = read_with_mcap(recording.bag)
    assert "__errors__" not in messages, messages["__errors__"]
    assert set(messages) == {f"{ns}/{topic}" for ns in FLEET for topic in ("observation", "action")}
    joinable = {ns: len(joinable_steps(messages, ns)) for ns in FLEET}
    for loop, steps in zip(recording.loops, (500, 400)):
        sim = loop.stats("sim")
        assert sim["steps"] == steps and len(messages[f"{loop.namespace}/observation"]) == steps + sim["episodes"]
        assert joinable[loop.namespace] == steps_an_answer_drove(sim), sim  # every answered step, recorded

    transitions, stats = load_transitions([recording.bag])
    assert own_transitions(transitions, messages) == joinable
    assert {info.namespace: info.transitions for info in stats.streams.values()} == joinable
    assert stats.join.duplicate_observations == stats.join.duplicate_actions == 0

    out = tmp_path / "run"
    result = trainer("bags", str(recording.bag), "--updates", "300", "--out", str(out), *SMALL)
    assert result.returncode == 0, result.stdout + result.stderr
    assert loop_lines(result.stdout) == joinable, result.stdout
    assert f"after 300 updates on {sum(joinable.values())} transitions" in result.stdout
    assert (out / "actor.safetensors").exists()


def test_a_made_to_order_fleet_bag_read_while_written_gives_each_loop_its_own(tmp_path):
    """Two loops with the same (episode, step) keys and the same receive times, one losing an
    action, the other an observation and a step to the fallback, written in chunks of 1 KiB
    and polled as they come: every transition is its own loop's, exactly the ones each loop
    makes by itself, and loop_summaries counts each loop's losses."""
    robot1 = make_loop([Episode(6, "truncated"), Episode(4, "terminated")], namespace="/robot1",
                       drop_act={(0, 3)}, loop_index=1)
    robot2 = make_loop([Episode(3, "terminated"), Episode(8, "truncated"), Episode(5, "open")], namespace="/robot2",
                       drop_obs={(1, 2)}, fallback={(2, 4)}, loop_index=2)
    messages = sorted(robot1.messages + robot2.messages, key=lambda m: m[3])  # stable: robot1 first at a tie
    got, ingestor = _written_and_polled(tmp_path / "fleet", messages)

    made = []
    for i in range(len(got)):
        loop, e, t = loop_of(got.obs[i]), int(got.episode[i]), int(got.step[i])
        assert np.array_equal(got.obs[i], obs_value(e, t, OBS_DIM, loop))
        assert np.array_equal(got.actions[i], act_value(e, t, ACT_DIM, loop))
        assert got.rewards[i] == np.float32(reward_value(e, t + 1, loop))
        assert np.array_equal(got.next_obs[i], obs_value(e, t + 1, OBS_DIM, loop))
        made.append((loop, e, t))
    expected = [(1, e, t) for e, t in robot1.expected] + [(2, e, t) for e, t in robot2.expected]
    assert sorted(made) == sorted(expected)  # each once, none across the loops

    lines = loop_summaries(ingestor.stats.streams)
    assert [line.split(":")[0] for line in lines] == ["loop /robot1", "loop /robot2"]
    assert lines[0].startswith(f"loop /robot1: {len(robot1.expected)} transitions; episodes: 1 terminated, "
                               "1 truncated, 0 open at the end; losses: 0 dropped observations, "
                               "1 observations without action, 0 steps the sim's fallback drove"), lines[0]
    assert lines[1].startswith(f"loop /robot2: {len(robot2.expected)} transitions; episodes: 1 terminated, "
                               "1 truncated, 1 open at the end; losses: 1 dropped observations, "
                               "0 observations without action, 1 steps the sim's fallback drove"), lines[1]
    assert ingestor.stats.join.duplicate_observations == 0 and not ingestor.stats.problems


def _written_and_polled(bag, messages: list) -> tuple[Transitions, BagIngestor]:
    """`messages` written into `bag` in 1 KiB chunks, the bag polled every 9 messages as it grows
    and closed: every transition read, and the ingestor (its statistics)."""
    writer = BagWriter(bag, chunk_size=1024, chunk_interval_s=None)
    ingestor = BagIngestor([bag])
    parts = []
    for i, (topic, type_name, data, stamp) in enumerate(messages):
        writer.write(topic, type_name, data, stamp)
        if i % 9 == 0:
            parts.append(ingestor.poll())
    writer.close()
    parts.append(ingestor.close())
    return Transitions.concatenate(parts), ingestor


def _written_late(messages: list, namespace: str, first: int, count: int, by: int) -> list:
    """`messages` with `count` actions of `namespace` from its `first` written `by` messages after
    the last of them, in their order: a recorder of several loops fell behind on one loop's
    action queue so (597 and 749 actions late, up to 1962 messages)."""
    actions = [i for i, m in enumerate(messages) if m[0] == f"{namespace}/action"][first:first + count]
    late = set(actions)
    kept = [m for i, m in enumerate(messages) if i not in late]
    at = actions[-1] - count + 1 + by
    return kept[:at] + [messages[i] for i in actions] + kept[at:]


def test_actions_written_hundreds_of_messages_late_are_joined_by_a_bag_read_while_written(tmp_path):
    """Two loops whose recorder wrote some actions 300 and 700 messages after their observation
    (past the next observations and an episode end), polled every 9 messages: every transition
    exactly once and no loss counted, but the one action truly dropped still is, by the end."""
    robot1 = make_loop([Episode(150, "truncated"), Episode(120, "terminated")], namespace="/robot1",
                       drop_act={(1, 40)}, loop_index=1)
    robot2 = make_loop([Episode(100, "terminated"), Episode(160, "open")], namespace="/robot2", loop_index=2)
    messages = sorted(robot1.messages + robot2.messages, key=lambda m: m[3])
    for namespace, first, count, by in [("/robot1", 10, 30, 300), ("/robot1", 140, 60, 300), ("/robot2", 50, 40, 700)]:
        messages = _written_late(messages, namespace, first, count, by)
    where = {(topic, stamp): i for i, (topic, _, _, stamp) in enumerate(messages)}
    start, period = 1_000_000_000, 1_000_000  # make_loop's: observation (e, t) at start + (101 e + t) period
    # /robot2's action (0, 89) is written after the observation (1, 0) that began its next episode.
    assert where["/robot2/action", start + 89 * period + period // 2] > where["/robot2/observation", start + 101 * period]
    got, ingestor = _written_and_polled(tmp_path / "fleet", messages)

    made = Counter((loop_of(got.obs[i]), int(got.episode[i]), int(got.step[i])) for i in range(len(got)))
    expected = Counter([(1, e, t) for e, t in robot1.expected] + [(2, e, t) for e, t in robot2.expected])
    assert made == expected  # each once
    for i in range(len(got)):
        assert np.array_equal(got.actions[i], act_value(int(got.episode[i]), int(got.step[i]), ACT_DIM, loop_of(got.obs[i])))
    join = {info.namespace: info.join for info in ingestor.stats.streams.values()}
    assert join["/robot1"].observations_without_action == 1  # (1, 40), dropped
    assert join["/robot2"].observations_without_action == 0
    assert join["/robot1"].actions_without_observation == join["/robot2"].actions_without_observation == 0
    assert join["/robot2"].open_episode_tails == 1 and join["/robot1"].open_episode_tails == 0


def wait_for_recorded(bag, topic: str, count: int, after_ns: int = 0, timeout: float = 120) -> None:
    """Until the bag holds `count` messages on `topic` that the recorder received after `after_ns`."""
    end = time.monotonic() + timeout
    while sum(log_time > after_ns for log_time, _ in read_with_mcap(bag).get(topic, [])) < count:
        assert time.monotonic() < end, f"{topic}: fewer than {count} messages recorded in {timeout} s"
        time.sleep(0.3)


def test_a_robot_killed_mid_run_the_other_loop_and_the_recorder_go_on(tmp_path, ros, trainer):
    """SIGKILL /robot2's sim_node and policy_node once the bag holds 300 of its observations:
    /robot1 goes on (300 more observations recorded after the kill, then a Ctrl-C), the recorder
    records all of it and closes the bag cleanly, and trainer bags uses both loops' data,
    /robot2's up to the kill. (Neither loop has a step count: one of 3000 steps ended before the
    other had 300, at 1300 steps/s on an idle machine.)"""
    recording = start_recording(ros, tmp_path, FLEET, [1, 2], [1_000_000, 1_000_000], max_episode_steps=100,
                                exploration="gaussian", sigma=0.3,
                                recorder_params={"namespaces": FLEET, "flush_period": 0.2})
    robot1, robot2 = recording.loops
    wait_for_recorded(recording.bag, "/robot2/observation", 300)
    killed_at = time.time_ns()  # the recorder's clock: log times are its receive times
    robot2.kill()
    wait_for_recorded(recording.bag, "/robot1/observation", 300, after_ns=killed_at)
    assert recording.recorder.proc.poll() is None, recording.recorder.log()
    assert robot1.sim.stop() == 0, robot1.sim.log()
    recorder_exit, recorder_log = stop_recording(recording)
    assert recorder_exit == 0, recorder_log

    messages = read_with_mcap(recording.bag)
    assert "__errors__" not in messages, messages["__errors__"]
    sim1 = robot1.stats("sim")
    assert len(messages["/robot1/observation"]) == sim1["steps"] + sim1["episodes"], sim1

    joinable = {ns: len(joinable_steps(messages, ns)) for ns in FLEET}
    assert joinable["/robot1"] == steps_an_answer_drove(sim1), sim1
    # /robot2 has no stats file (killed): each of its recorded observations that an answer reached
    # is a transition, but for the last answer, which the kill may have cut from the recorder.
    reached = sum(not m.fallback_action and m.step > 0 for _, m in messages["/robot2/observation"])
    assert 0 < reached - 1 <= joinable["/robot2"] <= reached, (reached, joinable)
    out = tmp_path / "run"
    result = trainer("bags", str(recording.bag), "--updates", "200", "--out", str(out), *SMALL)
    assert result.returncode == 0, result.stdout + result.stderr
    assert loop_lines(result.stdout) == joinable, result.stdout
    assert f"after 200 updates on {sum(joinable.values())} transitions" in result.stdout


def _recorder_statuses(diagnostics: list) -> list[dict[str, str]]:
    """The values of each /recorder status among the /diagnostics messages, in order."""
    return [{kv.key: kv.value for kv in status.values} for _, array in diagnostics for status in array.status
            if status.name == "/recorder: recording"]


def test_a_robot_started_while_the_other_is_down_is_recorded_from_its_first_message(tmp_path, ros):
    """A recorder of /robot1 and /robot2 with only /robot2's sim_node (wait_for_recorder) and
    policy_node running, as when /robot2 restarts while /robot1 is down: /robot1's topics never
    match (loop_matched stays false), the recorder names /robot2 in matched_loops, and /robot2's
    sim starts on that and is recorded from (0, 0) on, every observation and the first answers."""
    probe = ros.probe()
    diagnostics = probe.record(DiagnosticArray, "/diagnostics")
    recording = start_recording(ros, tmp_path, ["/robot2"], [2], [300],
                                recorder_params={"namespaces": FLEET, "diagnostics_period": 0.2})
    # The recorder reports on /diagnostics every 0.2 s while it runs: it names /robot2 once that
    # loop's topics all matched, and never calls the whole fleet matched.
    probe.spin_until(lambda: any("/robot2" in v["matched_loops"].split(",") for v in _recorder_statuses(diagnostics)),
                     60, "the recorder naming /robot2 in matched_loops")
    recorder_exit, recorder_log = stop_recording(recording)  # the sim must run its 300 steps
    assert recorder_exit == 0, recorder_log
    probe.spin_for(0.3)  # the statuses still in flight
    statuses = _recorder_statuses(diagnostics)
    assert {v["loop_matched"] for v in statuses} == {"false"}, statuses
    assert {v["matched_loops"] for v in statuses} <= {"", "/robot2"}, statuses
    assert "/robot1/observation: publisher matched" not in recorder_log
    robot2 = recording.loops[0]
    assert "ready: /recorder" in robot2.sim.log(), robot2.sim.log()
    messages = read_with_mcap(recording.bag)
    assert set(messages) == {"/robot2/observation", "/robot2/action"}
    sim = robot2.stats("sim")
    observations = [(m.episode, m.step) for _, m in messages["/robot2/observation"]]
    assert sim["steps"] == 300 and observations[0] == (0, 0)
    assert len(observations) == sim["steps"] + sim["episodes"]  # every observation the sim published
    actions = [(m.episode, m.step) for _, m in messages["/robot2/action"]]
    assert actions[:10] == [(0, step) for step in range(10)], actions[:10]


@pytest.mark.parametrize("params, message", [
    ({"namespaces": ["robot1"]}, "namespaces must be absolute ROS namespaces ('/robot1'): 'robot1': namespace must "
                                 "be absolute, it must lead with a '/'"),
    ({"namespaces": ["/robot1", "/robot2", "/robot1"]}, "namespaces must name each loop once: /robot1 given twice"),
    ({"namespaces": ["/robot1/"]}, "'/robot1/': namespace must not end with a '/'"),
    ({"namespaces": [""]}, "namespaces must be absolute ROS namespaces ('/robot1'): '': namespace must not be empty"),
    ({"namespaces": ["/robot1", "/robot-1"]}, "'/robot-1': namespace must not contain characters other than "
                                              "alphanumerics, '_', or '/'"),
    ({"namespaces": ["/1robot"]}, "'/1robot': namespace must not have a token that starts with a number"),
    ({"namespaces": ["/robot1"], "record_loop": False}, "are loops to record, and record_loop is false"),
])
def test_bad_namespaces_are_one_line_and_exit_2(tmp_path, ros, params, message):
    recorder = ros.node("recorder", {"output": str(tmp_path / "bag"), **params})
    assert recorder.wait(60) == 2, recorder.log()
    log = recorder.log()
    assert message in log and "Traceback" not in log, log
    assert len([line for line in log.splitlines() if "error" in line.lower() or "FATAL" in line]) == 1, log
    assert not (tmp_path / "bag").exists()
