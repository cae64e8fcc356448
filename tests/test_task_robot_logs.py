"""One reward function serves training in sim and training from the robot's own logs (issue 22),
end to end with real processes: sim_node runs examples/cart_pole/task.yaml with
interface:=ros2_control, policy_node explores on it through the task's interface file, and two
recorders log the run: one what a robot would give (joint_states, sensors/pole_gyro and the
forward_command_controller commands), the other sim_node's Observation messages, which carry the
reward the sim computed for each step. `trainer bags --interface --reward reward.py:balance`
trains on the robot's log alone, and the rewards it composes there are the sim's.

What a reward cannot show from this log is where the pole fell: sim_node sends a terminal state
on Observation only, and its next joint_states is the reset state (the xfail test below)."""

from __future__ import annotations

import signal
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from conftest import run_trainer
from ddpg_ros.bags import BagWriter, Transitions
from ddpg_ros.ddpg.checkpoint import load_policy
from ddpg_ros.interface.for_env import interface_for_env
from ddpg_ros.interface.file import FLOAT64_ARRAY, JOINT_STATE, load_interface
from ddpg_ros.task.env import current_digest
from helpers.recording_support import read_with_mcap, wait_for_log
from helpers.ros_testing import ROOT, RosProcesses, read_json
from trainer.robot_logs import LogReadOptions, RobotLogIngestor

pytestmark = pytest.mark.timeout(300)

TASK = ROOT / "examples" / "cart_pole" / "task.yaml"
REWARD = "examples/cart_pole/reward.py:balance"
COMMANDS = "forward_command_controller/commands"
ROBOT_TOPICS = ["joint_states", "sensors/pole_gyro", COMMANDS]
STEPS = 400  # an exploring actor of 300 steps drops the pole within 10 to 25 steps: about 27 episodes
# No episode ends on a pause in the commands: a lockstep loop's commands come as fast as the sim
# steps (1.8 ms apart here), so any gap (the default is five of those periods) would end one at a
# hiccup of the machine, and the sim's resets make no pause. The robot log marks no reset (the
# xfail test below): the episodes are the sim's, from its Observation messages.
EPISODE_GAP_S = float("inf")


@dataclass
class LoggedRun:
    interface: Path
    robot_log: Path
    observations: list  # sim_node's Observation messages as the other recorder logged them
    messages: dict      # per topic, in the robot's log (its recorder's count)


def train_actor(out: Path) -> Path:
    """An actor of the task after 300 steps of `trainer gym` (200 random, 100 with updates)."""
    result = run_trainer("gym", "--env", str(TASK), "--steps", "300", "--learning-starts", "200", "--hidden", "32",
                         "32", "--batch-size", "32", "--eval-every", "300", "--eval-episodes", "1", "--no-progress",
                         "--threads", "1", "--out", str(out))
    assert result.returncode == 0, result.stderr
    return out / "actor.safetensors"


def run_logged_loop(ros: RosProcesses, tmp: Path, actor: Path, interface: Path) -> None:
    """sim_node and policy_node in lockstep over the task's ros2_control topics, both recorders on.

    Start order makes the logs whole: the policy's command publisher is there before the sim
    starts, and the sim waits for three joint_states subscribers: the policy, the robot's
    recorder (which finds the gyro beside it: the sim makes that publisher first) and the sim's
    recorder. That one records joint_states only so that the sim waits for it: it subscribes to
    an extra topic once it has found the sim, so the sim that sees this subscription has seen the
    recorder's /observation subscription announced before it. Without it, a loaded 2-core
    machine lost the first 194 of 428 observations to a late match."""
    policy = ros.node("policy_node", {"checkpoint": str(actor), "interface": str(interface), "exploration": "gaussian",
                                      "exploration_sigma": 0.3, "seed": 2})
    robot_log = ros.node("recorder", {"output": str(tmp / "robot_log"), "record_loop": False, "topics": ROBOT_TOPICS,
                                      "stats_file": str(tmp / "robot_log.json")})
    sim_log = ros.node("recorder", {"output": str(tmp / "sim_log"), "topics": ["joint_states"],
                                    "stats_file": str(tmp / "sim_log.json")})
    wait_for_log(robot_log, f"/{COMMANDS}: publisher matched", 60)
    sim = ros.node("sim_node", {"env_id": str(TASK), "interface": "ros2_control", "mode": "lockstep",
                                "max_steps": STEPS, "seed": 1, "action_timeout": 2.0, "min_subscribers": 3,
                                "stats_file": str(tmp / "sim.json")})
    assert sim.wait(120) == 0, sim.log()
    time.sleep(0.5)  # the last command in flight
    assert policy.stop() == 0, policy.log()
    for recorder in (robot_log, sim_log):
        recorder.proc.send_signal(signal.SIGINT)
        assert recorder.wait(30) == 0, recorder.log()
    stats = read_json(tmp / "sim.json")
    assert stats["steps"] == STEPS and stats["deadline_misses"] == 0 and not any(stats["rejected"].values()), stats


@pytest.fixture(scope="module")
def logged(tmp_path_factory) -> LoggedRun:
    tmp = tmp_path_factory.mktemp("task_robot_logs")
    interface = tmp / "interface.yaml"
    written = run_trainer("interface", "--env", str(TASK), "--out", str(interface))
    assert written.returncode == 0, written.stderr
    actor = train_actor(tmp / "gym")
    ros = RosProcesses(tmp)
    try:
        run_logged_loop(ros, tmp, actor, interface)
    except BaseException:
        ros.close(show_logs=True)
        raise
    ros.close(show_logs=False)
    assert read_json(tmp / "sim_log.json")["messages"].keys() == {"/observation", "/joint_states"}
    observations = [message for _, message in read_with_mcap(tmp / "sim_log")["/observation"]]
    return LoggedRun(interface, tmp / "robot_log", observations, read_json(tmp / "robot_log.json")["messages"])


@pytest.fixture(scope="module")
def composed(logged) -> Transitions:
    """What trainer bags composes from the robot's log, in-process (RobotLogIngestor, as the CLI reads it)."""
    options = LogReadOptions(load_interface(logged.interface), reward=str(ROOT / REWARD), episode_gap_s=EPISODE_GAP_S)
    return RobotLogIngestor([logged.robot_log], options, act_dim=1).poll()


def pair_with_the_sims_steps(transitions: Transitions, observations: list) -> list[tuple[int, int]]:
    """(index of obs, index of next_obs) among `observations` for each transition, found by value:
    the log's float64 joints and gyro rounded to float32 are the Observation's values bit for bit."""
    by_value = {np.asarray(m.observation, dtype=np.float32).tobytes(): i for i, m in enumerate(observations)}
    assert len(by_value) == len(observations)  # every state of the run differs: a value names one step
    pairs = [(by_value.get(obs.tobytes()), by_value.get(next_obs.tobytes()))
             for obs, next_obs in zip(transitions.obs, transitions.next_obs)]
    unknown = [k for k, pair in enumerate(pairs) if None in pair]
    assert not unknown, f"transitions {unknown[:10]} (of {len(pairs)}) join states the sim never had"
    return pairs


def ends_episode(message) -> bool:
    return message.terminated or message.truncated


def test_the_robot_log_holds_each_state_the_policy_acted_on(logged):
    acted_on = sum(1 for m in logged.observations if not ends_episode(m))
    assert len(logged.observations) == STEPS + logged.observations[-1].episode + 1  # every step and reset
    assert logged.messages == {f"/{topic}": acted_on for topic in ROBOT_TOPICS}, logged.messages
    assert len({m.step for m in logged.observations if ends_episode(m)}) > 3  # exploring: the episodes vary


def test_trainer_bags_trains_on_the_robot_log_with_the_tasks_reward(logged, composed, tmp_path):
    out = tmp_path / "run"
    result = run_trainer("bags", str(logged.robot_log), "--interface", str(logged.interface), "--reward", REWARD,
                         "--env", "examples/cart_pole/task.yaml", "--episode-gap", str(EPISODE_GAP_S), "--updates",
                         "100", "--batch-size", "32", "--hidden", "32", "32", "--eval-every", "100", "--eval-episodes",
                         "1", "--threads", "1", "--no-progress", "--out", str(out))
    assert result.returncode == 0, result.stdout + result.stderr
    assert f"{len(composed)} transitions in" in result.stdout, result.stdout  # what the in-process read composed
    _, meta = load_policy(out / "actor.safetensors")
    assert meta.env_id == str(TASK) and meta.task_digest == current_digest(TASK)
    assert (meta.obs_dim, meta.act_dim) == (7, 1) and meta.step == 100


def test_the_composed_rewards_are_the_sims_transition_by_transition(logged, composed):
    """Each transition between two states of one episode is the sim's step, with the sim's reward:
    balance on the log's float32 observation is the sim's on its float64 state to 2e-7 (two float32
    steps at 1; measured: at most 6e-8, one step)."""
    observations = logged.observations
    pairs = pair_with_the_sims_steps(composed, observations)
    within = np.array([j == i + 1 for i, j in pairs])
    steps = [(i, i + 1) for i in range(len(observations) - 1)
             if observations[i + 1].episode == observations[i].episode and not ends_episode(observations[i + 1])]
    assert [pair for pair, one_step in zip(pairs, within) if one_step] == steps  # every one, once, in order
    sim_rewards = [observations[j].reward for (_, j), one_step in zip(pairs, within) if one_step]
    np.testing.assert_allclose(composed.rewards[within], sim_rewards, rtol=0, atol=2e-7)
    assert not composed.terminated[within].any()  # the sim ended none of these steps
    # The others are one a reset, each joining the last state acted on to the next episode's first
    # (the next test): the reset after observation i + 1, an episode end, by the sim's messages.
    resets = [(i, i + 2) for i in range(len(observations) - 2) if ends_episode(observations[i + 1])]
    assert len(resets) == observations[-1].episode  # every episode but the last ended
    assert [pair for pair, one_step in zip(pairs, within) if not one_step] == resets
    assert all(observations[j].step == 0 and observations[j].episode == observations[i].episode + 1
               for i, j in resets)


@pytest.mark.xfail(strict=True, reason="sim_node's ros2_control face publishes a terminal state on Observation only "
                                       "and resets at once: the robot log holds no fallen state, and its commands run "
                                       "on across each reset (one transition a reset: 27 of 400 in a run; none "
                                       "terminated)")
def test_each_fall_ends_an_episode_terminated_and_no_transition_spans_a_reset(logged, composed):
    pairs = pair_with_the_sims_steps(composed, logged.observations)
    spanning = [(i, j) for i, j in pairs if logged.observations[j].episode != logged.observations[i].episode]
    assert not spanning, f"{len(spanning)} of {len(pairs)} transitions span a reset"
    assert composed.terminated.sum() == sum(m.terminated for m in logged.observations)


def test_a_log_received_out_of_order_is_composed_in_the_order_it_was_sent(tmp_path):
    """A recorder logs each message when its executor serves it, which need not be the order the
    messages were sent in: here every step's command is logged before its gyro and joint_states,
    1 ms after they were sent. What the command answers is what was sent before it."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    period_ns, states = 2_000_000, 0.01 * np.arange(20)
    with BagWriter(tmp_path / "log") as writer:
        for k, x in enumerate(states):
            sent = 10**18 + k * period_ns
            messages = [("/sensors/pole_gyro", FLOAT64_ARRAY, Float64MultiArray(data=[x, 2 * x, 3 * x])),
                        ("/joint_states", JOINT_STATE, JointState(name=["slider", "hinge"], position=[x, -x],
                                                                  velocity=[4 * x, -4 * x])),
                        (f"/{COMMANDS}", FLOAT64_ARRAY, Float64MultiArray(data=[-x]))]
            for n, (topic, type_name, message) in reversed(list(enumerate(messages))):
                writer.write(topic, type_name, serialize_message(message), sent + 1_000_000 + (2 - n) * 1000,
                             sent_ns=sent + n * 1000)
    options = LogReadOptions(interface_for_env(str(TASK)), reward=str(ROOT / REWARD), episode_gap_s=EPISODE_GAP_S)
    transitions = RobotLogIngestor([tmp_path / "log"], options, act_dim=1).poll()
    expected = np.float32([[x, -x, 4 * x, -4 * x, x, 2 * x, 3 * x] for x in states])
    np.testing.assert_array_equal(transitions.obs, expected[:-1])
    np.testing.assert_array_equal(transitions.next_obs, expected[1:])
    np.testing.assert_array_equal(transitions.actions[:, 0], np.float32(-states[:-1]))
