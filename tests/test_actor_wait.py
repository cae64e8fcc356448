"""A lockstep loop whose policy_node waits for its first actor on actor_topic (issue 23): the
policy subscribes to its observations only once it can answer them, so the sim, which waits for
a node that subscribes to its observations and publishes actions, starts with the first actor
and misses nothing, where before it stepped on the fallback and counted every timeout a miss."""

from __future__ import annotations


import pytest
from ddpg_ros_msgs.msg import Action, Observation
from ddpg_ros_msgs.msg import Policy as PolicyMessage

from ddpg_ros.ros import loop_qos
from helpers.policy_messages import message
from helpers.recording_support import wait_for_log
from helpers.ros_testing import Lifecycle, make_checkpoint, read_json

pytestmark = pytest.mark.timeout(200)

ENV = "Pendulum-v1"
ACTOR_TOPIC = "/ddpg_ros/actor"
STEPS = 200
FIRST_ACTOR_AFTER_S = 3.0  # 15 action timeouts of 0.2 s: each one a miss where the sim did not wait


def _configure_and_activate(probe, node_name: str, node) -> None:
    from lifecycle_msgs.msg import Transition

    lifecycle = Lifecycle(probe, node_name)
    for transition in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
        assert lifecycle.change(transition), node.log()


@pytest.mark.parametrize("managed", [False, True], ids=["unmanaged", "managed"])
def test_the_sim_waits_for_the_first_actor_and_misses_nothing(tmp_path, ros, managed):
    probe = ros.probe()
    observations = probe.record(Observation, "observation")
    actions = probe.record(Action, "action")
    actor_pub = probe.node.create_publisher(PolicyMessage, ACTOR_TOPIC, loop_qos.ACTOR_QOS)
    policy = ros.node("policy_node", {"actor_topic": ACTOR_TOPIC, "managed": managed,
                                      "stats_file": str(tmp_path / "policy.json")})
    sim = ros.node("sim_node", {"env_id": ENV, "mode": "lockstep", "max_steps": STEPS, "action_timeout": 5.0,
                                "stats_file": str(tmp_path / "sim.json")})
    if managed:
        _configure_and_activate(probe, "/policy_node", policy)
        wait_for_log(policy, f"answering observations once an actor comes on {ACTOR_TOPIC}", 30)
    wait_for_log(policy, f"waiting for an actor on {ACTOR_TOPIC}", 30)
    wait_for_log(sim, "waiting for a policy", 30)
    probe.spin_for(FIRST_ACTOR_AFTER_S)
    assert not observations, "the sim started stepping before the policy had an actor"

    data = make_checkpoint(tmp_path / "actor.safetensors", ENV, seed=3).read_bytes()
    actor_pub.publish(message(data, 1, env_id=ENV))
    assert sim.wait(120) == 0, sim.log()
    probe.spin_for(0.5)  # the last answers in flight
    stats = read_json(tmp_path / "sim.json")
    assert stats["steps"] == STEPS and stats["deadline_misses"] == 0, stats
    first = observations[0][1]
    assert (first.episode, first.step) == (0, 0)
    answer = next(a for _, a in actions if (a.episode, a.step) == (0, 0))
    assert answer.policy_version == 1
    assert {a.policy_version for _, a in actions} == {1}
    assert "answering from now on: subscribed to /observation" in policy.log()
    assert policy.stop() == 0, policy.log()
    assert read_json(tmp_path / "policy.json")["skipped"].get("no_actor", 0) == 0
