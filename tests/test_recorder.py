"""The recorder as a real process on the real loop (sim_node + policy_node), its bags read back
by readers that are not ours: the mcap library with mcap_ros2's decoder, and rosbags."""

from __future__ import annotations

import re
import signal
import sys
import time
from pathlib import Path

import pytest
import yaml

from ddpg_ros.bags import load_transitions
from helpers.recording_support import joinable_steps, read_with_mcap, record_loop, wait_for_log
from helpers.ros_testing import make_checkpoint, read_json

pytestmark = pytest.mark.timeout(240)


def test_every_published_message_is_in_the_bag(tmp_path, ros):
    """HalfCheetah in lockstep: observation, action and the extra topic joint_states, counted
    against what sim_node and policy_node say they published; stopped with SIGTERM."""
    loop = record_loop(ros, tmp_path, env_id="HalfCheetah-v5", steps=1200, max_episode_steps=250,
                       exploration="gaussian", extra_topics=["joint_states"], stop_signal="SIGTERM")
    assert loop.recorder_exit == 0, loop.recorder_log
    sim, policy = loop.sim, loop.policy
    # Each episode starts with a reset observation, then one per step.
    published_obs = sim["steps"] + sim["episodes"]
    # The policy answers every step's observation, and maybe the last one the sim never applies.
    assert sim["episodes"] == 5 and sim["steps"] == 1200 and policy["answered"] in (1200, 1201)

    messages = read_with_mcap(loop.bag)
    assert "__errors__" not in messages, messages.get("__errors__")
    observations = [m for _, m in messages["/observation"]]
    actions = [m for _, m in messages["/action"]]
    joints = [m for _, m in messages["/joint_states"]]
    assert len(observations) == published_obs
    assert len(actions) == policy["answered"]
    assert len(joints) == published_obs  # one per observation
    obs_keys = [(m.episode, m.step) for m in observations]
    assert len(set(obs_keys)) == len(obs_keys)
    assert {(a.episode, a.step) for a in actions} <= set(obs_keys)
    assert all(m.header.frame_id == "HalfCheetah-v5" and len(m.observation) == 17 for m in observations)
    assert all(len(a.action) == 6 and a.exploratory for a in actions)
    assert len(joints[0].name) == len(joints[0].position) > 0

    # metadata.yaml: final counts, and the QoS the publishers offered (reliable), per topic.
    info = yaml.safe_load((loop.bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    assert counts == {"/observation": published_obs, "/action": policy["answered"], "/joint_states": published_obs}
    for t in info["topics_with_message_count"]:
        assert [q["reliability"] for q in t["topic_metadata"]["offered_qos_profiles"]] == ["reliable"]
    assert loop.recorder["messages"] == counts

    # rosbags, a third reader, opens it through metadata.yaml as `ros2 bag` would.
    from rosbags.rosbag2 import Reader

    with Reader(loop.bag) as reader:
        assert reader.message_count == 2 * published_obs + policy["answered"]

    # And our transitions: every step of every episode, nothing dropped.
    transitions, stats = load_transitions([loop.bag])
    assert len(transitions) == 1200 and not stats.problems
    assert stats.join.episodes_truncated == 4 and stats.join.open_episode_tails == 1  # 1200 = 4 x 250 + 200
    assert stats.join.dropped_observations == 0


def recorded_observations(bag: Path, ns: str) -> list:
    return [m for _, m in read_with_mcap(bag).get(f"{ns}/observation", [])]


def test_sigkill_loses_nothing_older_than_a_flush(tmp_path, ros):
    """Realtime at 100 Hz in a namespace, split every 2 s, flushed every 0.5 s. Once the loop
    has stopped and a flush has passed, every observation the sim published is on disk: a
    SIGKILL then loses none of them, and the bag stays readable (mcap's own reader, and our
    ingest finds exactly what its messages join into). A kill mid-write is
    test_faults_data's."""
    ns = "/robot7"
    ckpt = make_checkpoint(tmp_path / "actor.safetensors", "Pendulum-v1")
    bag = tmp_path / "bag"
    sim = ros.node("sim_node", {
        "env_id": "Pendulum-v1", "mode": "realtime", "rate_hz": 100.0, "max_episode_steps": 100, "max_steps": 450,
        "wait_for_recorder": True, "stats_file": str(tmp_path / "sim.json")}, namespace=ns)
    recorder = ros.node("recorder", {"output": str(bag), "flush_period": 0.5, "max_file_duration": 2.0}, namespace=ns)
    policy = ros.node("policy_node", {"checkpoint": str(ckpt)}, namespace=ns)
    assert sim.wait(120) == 0, sim.log()
    published = read_json(tmp_path / "sim.json")
    expected = published["steps"] + published["episodes"]  # a reset observation opens each episode
    end = time.monotonic() + 30
    while len(recorded_observations(bag, ns)) < expected and time.monotonic() < end:
        time.sleep(0.5)
    recorder.proc.send_signal(signal.SIGKILL)
    assert recorder.wait(10) == -signal.SIGKILL
    policy.stop()  # the sim and the recorder have ended

    assert len(list(bag.glob("*.mcap"))) >= 2  # split by duration
    messages = read_with_mcap(bag)
    keys = [(m.episode, m.step) for _, m in messages[f"{ns}/observation"]]
    assert keys == [(e, t) for e in range(5) for t in range(101)][:expected], (len(keys), expected)
    assert (bag / "metadata.yaml").exists()  # it lists the files started so far
    transitions, stats = load_transitions([bag])
    assert sorted(zip(transitions.episode.tolist(), transitions.step.tolist())) == sorted(
        joinable_steps(messages, ns)), stats.summary()


def test_a_recorder_that_recorded_nothing_leaves_no_bag_in_the_way_of_the_next(tmp_path, ros):
    """A fleet launch whose sims die at start (a bad env id): its recorder, stopped without a
    message, used to leave a bag of metadata.yaml alone, and the corrected rerun's recorder was
    refused ('exists and is not an empty directory; not overwriting'). The bag is removed, the
    folders it was made in stay, and a second recorder of the same output starts."""
    bag = tmp_path / "f3" / "bag"
    first = ros.node("recorder", {"output": str(bag)})
    wait_for_log(first, "recording", 60)
    assert (bag / "metadata.yaml").exists() or bag.is_dir()
    assert first.stop() == 0, first.log()
    assert "no message recorded, so no bag is left there" in first.log(), first.log()
    assert not bag.exists() and (tmp_path / "f3").is_dir()
    second = ros.node("recorder", {"output": str(bag)})
    wait_for_log(second, "recording", 60)
    assert second.stop() == 0 and not bag.exists(), second.log()


def test_bad_parameters_exit_2_without_touching_the_output(tmp_path, monkeypatch, ros):
    """Also: `ros2 run ddpg_ros recorder` finds this recorder through the ament index."""
    from test_ros_install import ros2run_find

    monkeypatch.setenv("AMENT_PREFIX_PATH", sys.prefix)
    found = ros2run_find("ddpg_ros", "recorder")
    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "x").write_text("not a bag")
    cases = [({"output": str(tmp_path / "a"), "compression": "bzip9"}, "compression must be one of"),
             ({"output": str(taken)}, "exists and is not an empty directory"),
             ({"output": str(tmp_path / "b"), "record_loop": False}, "nothing to record")]
    nodes = [ros.node("recorder", params, executable_path=found if i == 0 else None)
             for i, (params, _) in enumerate(cases)]
    for node, (params, message) in zip(nodes, cases):
        assert node.wait(60) == 2, node.log()
        assert message in node.log()
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    assert [p.name for p in taken.iterdir()] == ["x"]


def test_namespaces_slash_records_the_root_loop(tmp_path, ros):
    """'/' is no bad namespace (those are test_fleet_bags' test_bad_namespaces_are_one_line_and_exit_2):
    it names the root loop, as diagnostics.loop_namespace('/observation') does and as a root sim_node
    waits for it in matched_loops. The recorder runs in /lab, where its own loop would be /lab/...,
    so the bag's /observation and /action can only come from namespaces:=['/']."""
    bag, steps = tmp_path / "bag", 30
    sim = ros.node("sim_node", {"env_id": "Pendulum-v1", "mode": "lockstep", "max_steps": steps, "seed": 0,
                                "action_timeout": 1.0, "wait_for_recorder": True})
    recorder = ros.node("recorder", {"output": str(bag), "namespaces": ["/"]}, namespace="/lab")
    wait_for_log(recorder, "/observation: publisher matched", 60)  # the sim's; the policy publishes /action
    ros.node("policy_node", {"checkpoint": str(make_checkpoint(tmp_path / "actor.safetensors", "Pendulum-v1"))})
    assert sim.wait(120) == 0, sim.log()  # it started: it found the recorder ready for the loop '/'
    recorder.proc.send_signal(signal.SIGINT)
    assert recorder.wait(30) == 0, recorder.log()
    messages = read_with_mcap(bag)
    assert set(messages) == {"/observation", "/action"}, set(messages)
    assert len(messages["/observation"]) == steps + 1  # the reset's observation, then one per step


def test_extra_topics_take_the_qos_their_publishers_offer(tmp_path, ros):
    """A best-effort publisher (a reliable reader would never match it) and a latched,
    transient-local one that published before the recorder existed: both recorded, and the
    offered QoS written into metadata.yaml as the publishers offered it."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    probe = ros.probe()
    bag = tmp_path / "bag"
    fast = probe.node.create_publisher(String, "chatter", QoSProfile(
        depth=10, reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST))
    latched = probe.node.create_publisher(String, "/latched", QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    latched.publish(String(data="published before the recorder started"))
    recorder = ros.node("recorder", {
        "output": str(bag), "record_loop": False, "topics": ["chatter", "/latched"],
        "stats_file": str(tmp_path / "recorder.json")})
    probe.spin_until(lambda: "/chatter: publisher matched" in recorder.log()
                     and "/latched: publisher matched" in recorder.log(), 60, "the recorder's subscriptions")
    probe.spin_for(0.5)
    for i in range(100):
        fast.publish(String(data=f"message {i}"))
        probe.spin_for(0.005)
    probe.spin_for(1.0)
    assert recorder.stop() == 0, recorder.log()
    log = recorder.log()
    assert "subscribed to /chatter (std_msgs/msg/String, best_effort, volatile" in log
    assert "subscribed to /latched (std_msgs/msg/String, reliable, transient_local" in log
    messages = read_with_mcap(bag)
    assert "__errors__" not in messages, messages.get("__errors__")  # a cleanly closed bag reads whole
    assert [m.data for _, m in messages["/latched"]] == ["published before the recorder started"]
    chatter = [int(m.data.split()[1]) for _, m in messages["/chatter"]]
    # Best effort may drop some on a loaded machine; what arrived is in the bag, in order.
    assert chatter and chatter == sorted(set(chatter)) and set(chatter) <= set(range(100))
    assert read_json(tmp_path / "recorder.json")["messages"]["/chatter"] == len(chatter)
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    offered = {t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"][0]
               for t in info["topics_with_message_count"]}
    assert offered["/chatter"]["reliability"] == "best_effort"
    assert offered["/latched"]["durability"] == "transient_local"


def test_a_burst_sent_just_before_sigint_is_drained_into_the_bag(tmp_path, ros):
    """A reliable publisher bursts 3000 messages and the recorder gets SIGINT at once: it
    drains what its subscription was delivered before closing (most of the burst: 1983 of the
    2114 it recorded, on a loaded machine), and says how many it wrote so."""
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    count = 3000
    probe = ros.probe()
    bag = tmp_path / "bag"
    burst = probe.node.create_publisher(String, "burst", QoSProfile(
        depth=count, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST))
    recorder = ros.node("recorder", {"output": str(bag), "record_loop": False, "topics": ["burst"]})
    probe.spin_until(lambda: "/burst: publisher matched" in recorder.log(), 60, "the recorder's subscription")
    for i in range(count):
        burst.publish(String(data=str(i)))
    recorder.proc.send_signal(signal.SIGINT)
    probe.spin_until(lambda: recorder.proc.poll() is not None, 60, "the recorder's exit")  # the writer resends meanwhile
    assert recorder.stop() == 0, recorder.log()
    messages = read_with_mcap(bag)
    assert "__errors__" not in messages, messages.get("__errors__")
    # A reliable writer's messages come in order, so the bag holds the burst's start, whole: all of
    # it unless the machine dropped some on the way and the writer's repair (a heartbeat away, 3 s
    # in Fast DDS) came after the recorder had gone quiet (2114 of 3000 with two CPU hogs).
    recorded = [int(m.data) for _, m in messages["/burst"]]
    assert recorded == list(range(len(recorded))), recorded[:20]
    drained = re.search(r"stopping: (\d+) messages written while draining", recorder.log())
    assert drained and 0 < int(drained.group(1)) <= len(recorded), recorder.log()
