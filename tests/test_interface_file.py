"""policy_node's interface file: what it accepts, what it refuses (and says why), and the file
`trainer interface` writes for a MuJoCo env, checked against the env's own observation."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from ddpg_ros.envs import EnvError, make_env
from ddpg_ros.joints import MujocoJoints
from ddpg_ros.interface.file import (InterfaceError, check_against_actor, dump_interface, load_interface,
                                         parse_interface)
from ddpg_ros.interface.messages import CommandBuilder, CommandReader, Composer, Rejected
from ddpg_ros.interface.for_env import interface_for_env

GOOD = {
    "observation": [
        {"topic": "/joint_states", "type": "sensor_msgs/msg/JointState", "joints": ["slider", "hinge"],
         "field": "position"},
        {"topic": "/imu", "type": "sensor_msgs/msg/Imu", "field": "angular_velocity"},
        {"topic": "/odom", "type": "nav_msgs/msg/Odometry", "fields": ["twist.twist.linear.x"]},
        {"topic": "/features", "type": "std_msgs/msg/Float32MultiArray", "indices": [2, 0]},
    ],
    "action": {"topic": "/cmd_vel", "type": "geometry_msgs/msg/Twist", "fields": ["linear.x", "angular.z"],
               "low": [-1.0, -2.0], "high": [1.0, 2.0]},
    "max_age": 0.1,
}


def with_changes(**changes) -> dict:
    data = yaml.safe_load(yaml.safe_dump(GOOD))
    for dotted, value in changes.items():
        target, *path = dotted.split("__")
        node = data
        for key in [target, *path][:-1]:
            node = node[int(key)] if isinstance(node, list) else node[key]
        node[[target, *path][-1]] = value
    return data


def test_a_good_file_gives_sizes_paths_and_the_default_trigger():
    interface = parse_interface(GOOD)
    assert [s.size for s in interface.observation] == [2, 3, 1, 2] and interface.obs_dim == 8
    assert interface.observation[1].paths == ("angular_velocity.x", "angular_velocity.y", "angular_velocity.z")
    assert interface.trigger == "/joint_states" and interface.rate_hz == 0 and interface.max_age == 0.1
    assert interface.action.paths == ("linear.x", "angular.z")
    check_against_actor(interface, 8, 2)
    assert parse_interface(yaml.safe_load(dump_interface(interface))) == interface


@pytest.mark.parametrize("data, text", [
    ("just text", "must be a mapping"),
    ({"action": GOOD["action"]}, "'observation' must be a non-empty list"),
    (with_changes(observation__0__type="sensor_msgs/msg/JointStates"), "unknown message type"),
    (with_changes(observation__0__type="JointState"), "not a message type"),
    (with_changes(observation__0__field="torque"), "must be one of"),
    (with_changes(observation__1__field="angular_speed"), "Imu has no field 'angular_speed'"),
    (with_changes(observation__2__fields=["twist.twist.linear"]), None),  # a sub-message: its x, y, z
    (with_changes(observation__3__indices=[-1]), "list of indices >= 0"),
    (with_changes(observation__0__joints=["slider", "slider"]), "names a joint twice"),
    (with_changes(action__type="std_msgs/msg/Float32MultiArray"), "is not one of"),
    (with_changes(action__low=[-1.0]), "one value per action"),
    (with_changes(action__high=[-3.0, 2.0]), "each low below its high"),
    (with_changes(trigger="/nowhere"), "none of the observation topics"),
    (with_changes(rate_hz=50, trigger="/imu"), "either 'trigger' or 'rate_hz'"),
    (with_changes(max_age="soon"), "must be a number"),
    (with_changes(colour="red"), "unknown key(s) ['colour']"),
    (with_changes(observation__0__clip=[1, -1]), "low < high"),
])
def test_bad_files_are_refused_with_the_reason(data, text):
    if text is None:
        assert parse_interface(data).obs_dim == 10
        return
    with pytest.raises(InterfaceError) as err:
        parse_interface(data)
    assert text in str(err.value)


def test_sizes_must_be_the_actors(tmp_path):
    interface = parse_interface(GOOD)
    with pytest.raises(InterfaceError, match=r"2 \(/joint_states\) \+ 3 \(/imu\) \+ 1 \(/odom\) \+ 2 "
                                             r"\(/features\) = 8 values; the actor expects 17"):
        check_against_actor(interface, 17, 2)
    with pytest.raises(InterfaceError, match="action fields lists 2 values; the actor gives 6"):
        check_against_actor(interface, 8, 6)
    broken = tmp_path / "broken.yaml"
    broken.write_text("observation: [unclosed\n")
    with pytest.raises(InterfaceError, match="not YAML"):
        load_interface(broken)
    with pytest.raises(InterfaceError, match="(?i)no such file"):
        load_interface(tmp_path / "missing.yaml")


def joint_state(names, positions, velocities=None) -> JointState:
    return JointState(name=list(names), position=[float(v) for v in positions],
                      velocity=[float(v) for v in (velocities if velocities is not None else positions)])


def test_joints_are_picked_by_name_and_bad_messages_rejected():
    interface = parse_interface({
        "observation": [{"topic": "js", "type": "sensor_msgs/msg/JointState", "joints": ["b", "a"]},
                        {"topic": "f", "type": "std_msgs/msg/Float64MultiArray", "indices": [1]}],
        "action": {"topic": "c", "type": "std_msgs/msg/Float64MultiArray"}, "max_age": 0.5})
    composer = Composer(interface)
    with pytest.raises(Rejected) as err:
        composer.compose(0.0)
    assert err.value.reason == "no_input_yet"
    composer.receive("f", Float64MultiArray(data=[9.0, 8.0]), 0.0)
    for order in (["a", "b", "c"], ["c", "b", "a"]):
        values = {"a": 1.0, "b": 2.0, "c": 3.0}
        composer.receive("js", joint_state(order, [values[n] for n in order]), 0.1)
        assert composer.compose(0.2).tolist() == [2.0, 1.0, 8.0]
    cases = [
        (joint_state(["a", "c"], [1, 2]), 0.1, "missing_joint", "['b'] missing"),
        (JointState(name=["a", "b"], position=[1.0]), 0.1, "wrong_size", "2 names but 1 position"),
        (joint_state(["a", "b"], [math.nan, 1.0]), 0.1, "non_finite", "NaN"),
        (joint_state(["a", "b"], [1, 2]), 0.9, "too_old", "(max_age 0.5 s)"),  # f arrived at 0.0
    ]
    for msg, now, reason, text in cases:
        composer.receive("js", msg, 0.1)
        with pytest.raises(Rejected) as err:
            composer.compose(now)
        assert err.value.reason == reason and text in str(err.value)
    composer.receive("f", Float64MultiArray(data=[9.0]), 0.1)
    with pytest.raises(Rejected, match="1 values, index 1 wanted"):
        composer.compose(0.1)


def test_commands_carry_the_action_in_the_sinks_layout():
    trajectory = parse_interface({"observation": GOOD["observation"][:1], "action": {
        "topic": "t", "type": "trajectory_msgs/msg/JointTrajectory", "joints": ["j1", "j2"], "field": "velocities"}})
    msg = CommandBuilder(trajectory.action).build(np.array([0.5, -0.5]), period_s=0.01)
    assert msg.joint_names == ["j1", "j2"] and len(msg.points) == 1
    assert list(msg.points[0].velocities) == [0.5, -0.5] and not list(msg.points[0].positions)
    assert msg.points[0].time_from_start.nanosec == 10_000_000
    twist = CommandBuilder(parse_interface(GOOD).action).build(np.array([0.25, -1.5]))
    assert (twist.linear.x, twist.angular.z, twist.linear.y) == (0.25, -1.5, 0.0)


@pytest.mark.parametrize("env_id", ["HalfCheetah-v5", "Hopper-v5", "InvertedPendulum-v5"])
def test_the_generated_file_rebuilds_the_envs_observation_from_joint_states(env_id):
    interface = interface_for_env(env_id)
    env = make_env(env_id, seed=0)
    joints = MujocoJoints.of_env(env)
    composer = Composer(interface)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    for _ in range(50):
        obs, *_ = env.step(env.action_space.sample())
        shuffled = rng.permutation(len(joints.names))  # a robot lists its joints in its own order
        composer.receive("joint_states", joint_state(np.array(joints.names)[shuffled],
                                                     np.array(joints.positions())[shuffled],
                                                     np.array(joints.velocities())[shuffled]), 0.0)
        np.testing.assert_allclose(composer.compose(0.0), obs, rtol=1e-6, atol=1e-6)
    assert list(interface.action.joints) == joints.actuated_joint_names()
    env.close()


def test_envs_whose_observation_is_not_joint_states_are_refused():
    with pytest.raises(EnvError, match="observation\\[0\\] is not a position or velocity"):
        interface_for_env("Reacher-v5")
    with pytest.raises(EnvError, match="not a MuJoCo env"):
        interface_for_env("Pendulum-v1")


def test_recorded_trajectories_are_read_back_by_joint_name():
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    sink = parse_interface({"observation": GOOD["observation"][:1], "action": {
        "topic": "t", "type": "trajectory_msgs/msg/JointTrajectory", "joints": ["j1", "j2"],
        "field": "velocities"}}).action
    reader = CommandReader(sink, 2)
    built = CommandBuilder(sink).build(np.array([0.5, -0.25]), period_s=0.01)
    assert reader.read(built).tolist() == [0.5, -0.25]
    swapped = JointTrajectory(joint_names=["j2", "j1"], points=[JointTrajectoryPoint(velocities=[-0.25, 0.5])])
    assert reader.read(swapped).tolist() == [0.5, -0.25]  # the controller's own joint order
    cases = [
        (JointTrajectory(joint_names=["j1", "j3"], points=[JointTrajectoryPoint(velocities=[1.0, 2.0])]),
         "missing_joint", "joint(s) ['j2'] missing from the JointTrajectory"),
        (JointTrajectory(joint_names=["j1", "j2"], points=[JointTrajectoryPoint(velocities=[1.0])]),
         "wrong_size", "2 names but 1 velocities values"),
        (JointTrajectory(joint_names=["j1", "j2"], points=[]), "wrong_size", "without points"),
        (JointTrajectory(joint_names=["j1", "j2"], points=[JointTrajectoryPoint(velocities=[1.0, math.nan])]),
         "non_finite", "NaN"),
    ]
    for msg, reason, text in cases:
        with pytest.raises(Rejected) as err:
            reader.read(msg)
        assert err.value.reason == reason and text in str(err.value)
