"""What a subscriber that comes late sees (`ros2 topic echo`, Foxglove, a second recorder):
current data; and a recorder the sim is told to wait for still has the loop's first message
(the sim waits until the recorder reports on /diagnostics that its publishers are matched)."""

from __future__ import annotations

import pytest
from ddpg_ros_msgs.msg import Observation

from helpers.recording_support import read_with_mcap
from helpers.ros_testing import Probe, make_checkpoint, read_json

pytestmark = pytest.mark.timeout(180)


def echo_like_subscription(probe: Probe, topic: str, got: list):
    """Subscribe as `ros2 topic echo` does: with the durability and reliability every
    publisher offers (ros2cli's choose_qos), so a transient-local stream would replay its history."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    probe.spin_until(lambda: probe.node.get_publishers_info_by_topic(topic), 30, f"a publisher of {topic}")
    offered = [info.qos_profile for info in probe.node.get_publishers_info_by_topic(topic)]
    durability = (DurabilityPolicy.TRANSIENT_LOCAL if all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL
                                                          for q in offered) else DurabilityPolicy.VOLATILE)
    reliability = (ReliabilityPolicy.RELIABLE if all(q.reliability == ReliabilityPolicy.RELIABLE
                                                     for q in offered) else ReliabilityPolicy.BEST_EFFORT)
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, durability=durability, reliability=reliability)
    return probe.node.create_subscription(Observation, topic, got.append, qos)


def test_a_late_subscriber_gets_current_observations(tmp_path, ros):
    sim = ros.node("sim_node", {"env_id": "Pendulum-v1", "rate_hz": 50.0,
                                "max_episode_steps": 100000, "wait_for_policy": False})
    probe = ros.probe()
    probe.spin_until(lambda: "mode=realtime" in sim.log(), 60, "sim_node to start")
    probe.spin_for(3.0)  # 150 observations published before anyone listened
    got: list = []
    echo_like_subscription(probe, "/observation", got)
    probe.spin_until(lambda: got, 10, "an observation")
    now_ns = probe.node.get_clock().now().nanoseconds
    first = got[0]
    age_s = (now_ns - (first.header.stamp.sec * 10**9 + first.header.stamp.nanosec)) * 1e-9
    assert age_s < 1.0, f"the first observation is {age_s:.1f} s old (step {first.step})"
    assert first.step >= 100


def test_the_recorder_the_sim_waits_for_has_the_first_message(tmp_path, ros):
    # All three at once, as a launch file starts them: the sim waits for the policy and for the
    # recorder (wait_for_recorder), so nothing published is missing from the bag.
    ckpt = make_checkpoint(tmp_path / "actor.safetensors", "Pendulum-v1")
    bag = tmp_path / "bag"
    nodes = [
        ros.node("sim_node", {"env_id": "Pendulum-v1", "mode": "lockstep", "max_steps": 300,
                              "max_episode_steps": 100, "wait_for_recorder": True,
                              "stats_file": str(tmp_path / "sim.json")}),
        ros.node("policy_node", {"checkpoint": str(ckpt)}),
        ros.node("recorder", {"output": str(bag)}),
    ]
    sim = nodes[0]
    assert sim.wait(120) == 0, sim.log()
    for node in (nodes[1], nodes[2], nodes[0]):  # the policy, then the recorder (it drains its queues)
        node.stop()
    assert "starting the loop:" in sim.log() and "policy /policy_node, recorder /recorder" in sim.log()
    stats = read_json(tmp_path / "sim.json")
    recorded = read_with_mcap(bag)
    observations = [(m.episode, m.step) for _, m in recorded["/observation"]]
    assert observations[0] == (0, 0)
    assert len(observations) == stats["steps"] + stats["episodes"]  # every observation published
    # The policy's answers too: the recorder said it had matched the action publisher before the
    # sim started (without that handshake a loaded machine lost the first 170 of 301 actions).
    actions = {(m.episode, m.step) for _, m in recorded["/action"]}
    assert {(0, step) for step in range(10)} <= actions, sorted(actions)[:10]


def recording_status(matched: bool):
    from diagnostic_msgs.msg import DiagnosticArray

    from ddpg_ros.ros import diagnostics

    status = diagnostics.status(f"/probe: {diagnostics.RECORDING}", "recorder",
                                {diagnostics.LOOP_MATCHED: str(matched).lower()})
    return DiagnosticArray(status=[status])


def test_the_sim_waits_until_the_recorder_reports_its_publishers_matched(tmp_path, ros):
    from ddpg_ros_msgs.msg import Action
    from diagnostic_msgs.msg import DiagnosticArray

    from ddpg_ros.ros import loop_qos

    ckpt = make_checkpoint(tmp_path / "actor.safetensors", "Pendulum-v1")
    sim = ros.node("sim_node", {"env_id": "Pendulum-v1", "mode": "lockstep",
                                "wait_for_recorder": True})
    ros.node("policy_node", {"checkpoint": str(ckpt)})
    probe = ros.probe()  # subscribes to both topics, as a recorder does, and reports on /diagnostics
    observations = probe.record(Observation, "/observation")
    probe.record(Action, "/action")
    diag = probe.node.create_publisher(DiagnosticArray, "/diagnostics", loop_qos.DIAGNOSTICS_QOS)
    probe.spin_until(lambda: "waiting for" in sim.log() and "recorder /probe" in sim.log(), 60,
                     "the sim to see the probe as a recorder")
    for _ in range(6):  # 3 s of 'not matched yet', less than the grace given a silent recorder
        diag.publish(recording_status(matched=False))
        probe.spin_for(0.5)
    assert not observations, "the sim started before the recorder reported its publishers matched"
    probe.spin_until(lambda: (diag.publish(recording_status(matched=True)), observations)[1], 30,
                     "observations once the recorder reports loop_matched")
    assert "ready: /probe" in sim.log()
