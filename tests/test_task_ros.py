"""sim_node's ros2_control face for a task file (issue 22), real processes throughout: the topics
the task's interface file names, with the values the task's observation holds, and a trained
actor's loop closed through them by policy_node."""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest
from ddpg_ros_msgs.msg import Observation
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from ddpg_ros.interface.file import Interface, load_interface
from ddpg_ros.ros.lean import LeanWait
from helpers.ros_testing import ROOT, RosProcesses, new_domain, read_json

pytestmark = pytest.mark.timeout(300)

TASK = ROOT / "examples" / "cart_pole" / "task.yaml"
JOINTS = ["slider", "hinge"]       # the model's 1-DoF joints, in model order
GYRO = "sensors/pole_gyro"         # the task's one observed sensor: 3 values
COMMANDS = "forward_command_controller/commands"


def write_task_interface(trainer, path) -> Interface:
    """`trainer interface --env examples/cart_pole/task.yaml --out PATH`, as a user writes it: the
    joints' positions and velocities on joint_states, the gyro on its own topic, the push motor's command."""
    result = trainer("interface", "--env", str(TASK), "--out", str(path))
    assert result.returncode == 0, result.stderr
    interface = load_interface(path)
    assert [(s.topic, s.joints or s.indices) for s in interface.observation] == [
        ("joint_states", tuple(JOINTS)), ("joint_states", tuple(JOINTS)), (GYRO, (0, 1, 2))]
    assert interface.trigger == "joint_states" and interface.action.topic == COMMANDS
    return interface


def assert_sim_publishes_the_interface_topics(probe, interface: Interface) -> None:
    """sim_node's publishers are the interface's inputs with their types, and no other sensor; it
    subscribes the interface's command."""
    published = dict(probe.node.get_publisher_names_and_types_by_node("sim_node", "/"))
    for topic, type_name in interface.topics:
        assert published.get("/" + topic) == [type_name], (topic, published)
    assert {t for t in published if t.startswith("/sensors/")} == {"/" + GYRO}  # cart_accel is not observed
    subscribed = dict(probe.node.get_subscriber_names_and_types_by_node("sim_node", "/"))
    assert subscribed.get("/" + interface.action.topic) == [interface.action.type_name], subscribed


def test_sim_node_publishes_the_task_interface_topics_with_the_observation_values(tmp_path, ros, trainer):
    """The probe answers each joint_states with a command, as a policy would; every step's
    joint_states and gyro must be that step's Observation (float32 there) to the last bit."""
    interface = write_task_interface(trainer, tmp_path / "interface.yaml")
    sim = ros.node("sim_node", {"env_id": str(TASK), "interface": "ros2_control", "mode": "lockstep",
                                "action_timeout": 2.0, "max_steps": 120, "max_episode_steps": 40, "seed": 3,
                                "stats_file": str(tmp_path / "sim.json")})
    probe = ros.probe()
    observations = probe.record(Observation, "observation")
    gyro = probe.record(Float64MultiArray, GYRO)
    joint_states: list[JointState] = []
    command_pub = probe.publisher(Float64MultiArray, COMMANDS)

    def answer(msg: JointState) -> None:
        if not joint_states:  # the loop waits for this answer: its endpoints are all there
            assert_sim_publishes_the_interface_topics(probe, interface)
        joint_states.append(msg)
        command_pub.publish(Float64MultiArray(data=[math.sin(0.3 * len(joint_states))]))  # in [-1, 1]

    probe.subscribe(JointState, "joint_states", answer)
    probe.spin_until(lambda: sim.proc.poll() is not None, 120, "sim_node to finish its 120 steps")
    probe.spin_for(0.5)  # what it published last
    assert sim.stop() == 0, sim.log()
    stats = read_json(tmp_path / "sim.json")
    assert stats["deadline_misses"] == 0 and not any(stats["rejected"].values()), stats  # 1 value per command
    # A terminal or truncated state goes out as an Observation only (nothing answers it).
    acted_on = [m for _, m in observations if not (m.terminated or m.truncated)]
    assert len(acted_on) == len(joint_states) == len(gyro) and len(observations) > len(acted_on)
    for obs_msg, js, (_, sensor) in zip(acted_on, joint_states, gyro):
        obs = np.asarray(obs_msg.observation, dtype=np.float32)
        assert js.header.stamp == obs_msg.header.stamp and list(js.name) == JOINTS
        assert len(sensor.data) == 3
        np.testing.assert_array_equal(np.float32([*js.position, *js.velocity, *sensor.data]), obs)
    assert len({tuple(m.observation) for m in acted_on}) == len(acted_on)  # the physics moved


def train_actor(trainer, out) -> str:
    """An actor of the task, trained for 400 steps (200 random, then 200 with updates)."""
    result = trainer("gym", "--env", str(TASK), "--steps", "400", "--learning-starts", "200", "--hidden", "32", "32",
                     "--batch-size", "32", "--eval-every", "400", "--eval-episodes", "1", "--no-progress",
                     "--threads", "1", "--out", str(out))
    assert result.returncode == 0, result.stderr
    return str(out / "actor.safetensors")


def start_loop(ros: RosProcesses, tmp_path, name: str, checkpoint: str, interface_file: str | None):
    """sim_node and policy_node on a domain of their own, lockstep, over ddpg_ros_msgs or
    (with an interface file) the ros2_control face."""
    domain = new_domain()
    sim_params = {"env_id": str(TASK), "mode": "lockstep", "action_timeout": 2.0, "max_steps": 300,
                  "max_episode_steps": 100, "seed": 4, "stats_file": str(tmp_path / f"{name}.json")}
    policy_params = {"checkpoint": checkpoint}
    if interface_file:
        sim_params["interface"], policy_params["interface"] = "ros2_control", interface_file
    return ros.node("sim_node", sim_params, domain=domain), ros.node("policy_node", policy_params, domain=domain)


def test_a_trained_actor_closes_the_loop_through_the_interface_file(tmp_path, ros, trainer):
    checkpoint = train_actor(trainer, tmp_path / "run")
    interface_file = tmp_path / "interface.yaml"
    write_task_interface(trainer, interface_file)
    msgs_sim, _ = start_loop(ros, tmp_path, "msgs", checkpoint, None)
    sim, policy = start_loop(ros, tmp_path, "ros2_control", checkpoint, str(interface_file))
    for node in (msgs_sim, sim):
        assert node.wait(180) == 0, node.log()
    stats, msgs = read_json(tmp_path / "ros2_control.json"), read_json(tmp_path / "msgs.json")
    assert stats["steps"] == 300 and stats["deadline_misses"] == 0, stats  # every step answered by a command
    assert not any(stats["rejected"].values()) and stats["latency_ms"]["count"] >= 300 - len(stats["episode_returns"])
    assert len(stats["episode_returns"]) >= 3  # episodes ended (100 steps at most) and the next began
    # The gyro is taken before joint_states triggers the tick: each command answers the step's own state.
    assert stats["episode_returns"] == msgs["episode_returns"]
    assert policy.stop() == 0 and "Traceback" not in policy.log(), policy.log()
    assert f"{GYRO} (3)" in policy.log()


def copy_task(tmp_path, text: str):
    """A task file `text` in tmp_path beside copies of the example's model and reward."""
    for name in ("cart_pole.xml", "reward.py"):
        shutil.copy(TASK.parent / name, tmp_path / name)
    (tmp_path / "task.yaml").write_text(text)
    return tmp_path / "task.yaml"


SENSORS_ONLY = """model: cart_pole.xml
control_period: 0.02
observation:
  - {sensors: [pole_gyro, cart_accel]}
reward: reward.py:balance
episode_steps: 20
"""


def test_a_sensors_only_task_acts_on_its_first_sensor_published_last(tmp_path, ros, trainer):
    """No joints observed: the interface file triggers on the first sensor, so sim_node waits for a
    policy on that topic and publishes it after the other sensor, as it does joint_states."""
    task = copy_task(tmp_path, SENSORS_ONLY)
    result = trainer("interface", "--env", str(task), "--out", str(tmp_path / "interface.yaml"))
    assert result.returncode == 0, result.stderr
    assert load_interface(tmp_path / "interface.yaml").trigger == GYRO
    sim = ros.node("sim_node", {"env_id": str(task), "interface": "ros2_control", "mode": "lockstep",
                                "action_timeout": 2.0, "max_steps": 60, "stats_file": str(tmp_path / "sim.json")})
    probe = ros.probe()
    accel: list[Float64MultiArray] = []
    accel_subscription = probe.subscribe(Float64MultiArray, "sensors/cart_accel", accel.append)
    command_pub = probe.publisher(Float64MultiArray, COMMANDS)
    accel_before_gyro: list[int] = []

    def answer(msg: Float64MultiArray) -> None:
        LeanWait.take(accel_subscription)  # what policy_node takes before its trigger: published before it
        accel_before_gyro.append(len(accel))
        command_pub.publish(Float64MultiArray(data=[0.5]))

    probe.subscribe(Float64MultiArray, GYRO, answer)
    probe.spin_until(lambda: sim.proc.poll() is not None, 60, "sim_node to finish its 60 steps")
    assert sim.stop() == 0, sim.log()
    stats = read_json(tmp_path / "sim.json")
    assert stats["steps"] == 60 and stats["deadline_misses"] == 0 and len(stats["episode_returns"]) >= 3, stats
    assert accel_before_gyro == list(range(1, len(accel_before_gyro) + 1)) and len(accel_before_gyro) >= 57
    assert f"1 /{GYRO} subscribers" in sim.log()


@pytest.mark.parametrize("change, key", [
    (("- {sensors: [pole_gyro]}", "- {sensors: [pole_gyr]}"), "observation[2].sensors: the model has no sensor"),
    (("episode_steps: 500", "episode_step: 500"), "the file: unknown key(s) episode_step"),
])
def test_a_bad_task_file_is_one_fatal_line_naming_the_key(tmp_path, ros, change, key):
    text = TASK.read_text()
    assert change[0] in text
    bad = copy_task(tmp_path, text.replace(*change))
    sim = ros.node("sim_node", {"env_id": str(bad), "interface": "ros2_control"})
    assert sim.wait(60) == 2, sim.log()
    lines = sim.log().strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("[FATAL]") and key in lines[0], lines
