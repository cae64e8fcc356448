"""policy_node and sim_node with standard messages only (issue 12): a "robot" that speaks
sensor_msgs/JointState and takes ros2_control or Twist commands, real processes throughout."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest
import yaml
from ddpg_ros_msgs.msg import Action, Observation
from ddpg_ros_msgs.msg import Policy as PolicyMessage
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from ddpg_ros.ddpg.policy import Policy
from ddpg_ros.interface.file import dump_interface
from ddpg_ros.interface.for_env import interface_for_env
from ddpg_ros.ros import loop_qos
from helpers.odd_actors import nan_prone, policy_message, with_bounds
from helpers.ros_testing import Lifecycle, NodeProcess, Probe, RosProcesses, make_checkpoint, new_domain, read_json

pytestmark = pytest.mark.timeout(180)


def write_yaml(path, data) -> str:
    path.write_text(yaml.safe_dump(data) if isinstance(data, dict) else data)
    return str(path)


def until_answered(probe: Probe, send, answers: list, what: str, timeout: float = 30.0):
    """Send until the first answer arrives (discovery matches both ways some time after the
    graph shows it), so no later test message is lost."""
    end = time.monotonic() + timeout
    while not answers:
        assert time.monotonic() < end, f"no {what}"
        send()
        probe.spin_for(0.2)


def wait_for_new(probe: Probe, answers: list, count: int, what: str) -> None:
    probe.spin_until(lambda: len(answers) > count, 10, what)


def test_a_robot_with_its_joints_in_its_own_order_gets_the_actions_ddpg_ros_msgs_gets(tmp_path, ros):
    ckpt = make_checkpoint(tmp_path / "actor.safetensors", "HalfCheetah-v5", seed=3)
    interface = interface_for_env("HalfCheetah-v5")
    standard = ros.node("policy_node", {
        "checkpoint": str(ckpt), "interface": write_yaml(tmp_path / "i.yaml", dump_interface(interface))},
        namespace="/robot")
    ros.node("policy_node", {"checkpoint": str(ckpt)}, namespace="/msgs")
    probe = ros.probe()
    js_pub = probe.node.create_publisher(JointState, "/robot/joint_states", 10)
    obs_pub = probe.publisher(Observation, "/msgs/observation")
    commands = probe.record(Float64MultiArray, "/robot/forward_command_controller/commands")
    actions = probe.record(Action, "/msgs/action")
    names = ["rootx", "rootz", "rooty", "bthigh", "bshin", "bfoot", "fthigh", "fshin", "ffoot"]
    rng = np.random.default_rng(0)
    robot_order = list(rng.permutation(names))  # the robot's own joint order

    def joint_states(qpos, qvel) -> JointState:
        by_name = dict(zip(names, zip(qpos, qvel)))
        return JointState(name=robot_order, position=[float(by_name[n][0]) for n in robot_order],
                          velocity=[float(by_name[n][1]) for n in robot_order])

    def observation(qpos, qvel) -> Observation:
        msg = Observation()
        msg.header.stamp = probe.node.get_clock().now().to_msg()
        msg.header.frame_id = "HalfCheetah-v5"
        msg.observation = [float(v) for v in np.concatenate([qpos[1:], qvel])]  # HalfCheetah's _get_obs
        return msg

    zero = np.zeros(9)
    until_answered(probe, lambda: js_pub.publish(joint_states(zero, zero)), commands, "command")
    until_answered(probe, lambda: obs_pub.publish(observation(zero, zero)), actions, "action")
    for _ in range(10):
        qpos, qvel = rng.normal(size=9), rng.normal(size=9)
        n_commands, n_actions = len(commands), len(actions)
        js_pub.publish(joint_states(qpos, qvel))
        obs_pub.publish(observation(qpos, qvel))
        wait_for_new(probe, commands, n_commands, "a command")
        wait_for_new(probe, actions, n_actions, "an action")
        np.testing.assert_allclose(commands[-1][1].data, actions[-1][1].action, atol=1e-5)
    assert len({tuple(c.data) for _, c in commands[-10:]}) == 10  # ten states, ten different actions
    standard.stop()
    assert "interface" in standard.log() and "Traceback" not in standard.log()


BAD_INPUTS = ("missing_joint", "non_finite", "wrong_size", "too_old")


def skipped(reports: list, reason: str) -> int:
    """policy_node's count of inputs skipped for `reason` in its last of `reports` (/diagnostics)."""
    return policy_count(reports, f"skipped_{reason}")


def policy_count(reports: list, key: str) -> int:
    """policy_node's count `key` in its last of `reports` (/diagnostics; 0 before the first)."""
    for _, report in reversed(reports):
        for status in report.status:
            if status.name.endswith("policy_node: policy"):
                return int(float({kv.key: kv.value for kv in status.values}.get(key, 0)))
    return 0


TRAJECTORY_JOINTS = ["rootz", "rooty", "bthigh", "bshin", "bfoot", "fthigh", "fshin", "ffoot"]
TRAJECTORY_ACTUATED = TRAJECTORY_JOINTS[2:]


def trajectory_interface(tmp_path) -> str:
    """JointState positions (the trigger) and a Float64MultiArray of velocities in; a
    JointTrajectory of velocities out; inputs older than 0.4 s are not acted on."""
    return write_yaml(tmp_path / "i.yaml", {
        "observation": [
            {"topic": "joint_states", "type": "sensor_msgs/msg/JointState", "joints": TRAJECTORY_JOINTS,
             "field": "position"},
            {"topic": "velocities", "type": "std_msgs/msg/Float64MultiArray", "indices": list(range(9))}],
        "action": {"topic": "arm_controller/joint_trajectory", "type": "trajectory_msgs/msg/JointTrajectory",
                   "joints": TRAJECTORY_ACTUATED, "field": "velocities"},
        "max_age": 0.4})


class TwoInputRobot:
    """A robot publishing trajectory_interface's two inputs: velocities, then the JointState
    that triggers policy_node's tick."""

    def __init__(self, probe: Probe):
        self.probe = probe
        self.joint_states = probe.node.create_publisher(JointState, "joint_states", 10)
        self.velocities = probe.node.create_publisher(Float64MultiArray, "velocities", 10)

    def send(self, positions, names=TRAJECTORY_JOINTS, velocities=(0.1,) * 9) -> JointState:
        self.velocities.publish(Float64MultiArray(data=[float(v) for v in velocities]))
        self.probe.spin_for(0.05)
        msg = JointState(name=list(names), position=[float(p) for p in positions])
        msg.header.stamp = self.probe.node.get_clock().now().to_msg()
        self.joint_states.publish(msg)
        # The tick takes the newest message of every input, waiting ones too: the next state's
        # velocities go out only once this state has been acted on (or counted), as a robot's
        # next cycle comes after this one.
        self.probe.spin_for(0.1)
        return msg

    def send_bad_inputs(self) -> None:
        """One of each BAD_INPUTS, in order."""
        self.send([0.2] * 7, names=TRAJECTORY_JOINTS[1:])     # a joint missing
        self.send([math.nan] + [0.2] * 7)                     # NaN
        self.send([0.2] * 8, velocities=[0.1] * 5)            # an array too short for index 8
        self.velocities.publish(Float64MultiArray(data=[0.1] * 9))
        self.probe.spin_for(0.8)                              # velocities older than max_age 0.4 s
        self.joint_states.publish(JointState(name=TRAJECTORY_JOINTS, position=[0.2] * 8))


def test_bad_robot_messages_send_no_command_and_are_counted(tmp_path, ros):
    ckpt = make_checkpoint(tmp_path / "actor.safetensors", "HalfCheetah-v5")
    node = ros.node("policy_node", {"checkpoint": str(ckpt), "interface": trajectory_interface(tmp_path),
                                    "stats_file": str(tmp_path / "policy.json")})
    probe = ros.probe()
    robot = TwoInputRobot(probe)
    trajectories = probe.record(JointTrajectory, "arm_controller/joint_trajectory")
    reports = probe.record(DiagnosticArray, "/diagnostics")

    until_answered(probe, lambda: robot.send([0.0] * 8), trajectories, "trajectory")
    sent = robot.send([0.2] * 8)
    wait_for_new(probe, trajectories, 1, "a trajectory")
    first = trajectories[-1][1]
    assert first.joint_names == TRAJECTORY_ACTUATED and len(first.points) == 1
    assert len(first.points[0].velocities) == 6 and not first.points[0].positions
    assert first.header.stamp == sent.header.stamp  # the stamp of the input it answers
    count = len(trajectories)
    robot.send_bad_inputs()
    # Until policy_node's /diagnostics count all four as skipped: none of them was acted on.
    probe.spin_until(lambda: all(skipped(reports, reason) == 1 for reason in BAD_INPUTS), 15, "the four bad inputs counted")
    assert len(trajectories) == count, "a bad input was acted on"
    robot.send([0.3] * 8)
    wait_for_new(probe, trajectories, count, "a trajectory after the bad inputs")
    assert node.stop() == 0, node.log()
    stats = read_json(tmp_path / "policy.json")
    assert {k: v for k, v in stats["skipped"].items() if k != "no_input_yet"} == dict.fromkeys(  # (the warm-up's)
        BAD_INPUTS, 1), stats["skipped"]
    log = node.log()
    assert "joint(s) ['rootz'] missing" in log and "5 values, index 8 wanted" in log and "max_age 0.4 s" in log
    assert "Traceback" not in log


def test_imu_and_odometry_in_twist_out_on_a_timer(tmp_path, ros):
    ckpt = make_checkpoint(tmp_path / "actor.safetensors", "InvertedPendulum-v5")  # 4 in, 1 out
    interface = write_yaml(tmp_path / "i.yaml", {
        "observation": [{"topic": "imu", "type": "sensor_msgs/msg/Imu", "field": "angular_velocity"},
                        {"topic": "odom", "type": "nav_msgs/msg/Odometry", "fields": ["twist.twist.linear.x"]}],
        "action": {"topic": "cmd_vel", "type": "geometry_msgs/msg/Twist", "fields": ["angular.z"],
                   "low": [-0.5], "high": [0.5]},
        "rate_hz": 20})
    ros.node("policy_node", {"checkpoint": str(ckpt), "interface": interface})
    probe = ros.probe()
    imu_pub = probe.node.create_publisher(Imu, "imu", 10)
    odom_pub = probe.node.create_publisher(Odometry, "odom", 10)
    twists = probe.record(Twist, "cmd_vel")
    imu, odom = Imu(), Odometry()
    imu.angular_velocity.x, imu.angular_velocity.y, imu.angular_velocity.z = 0.3, -0.2, 0.1
    odom.twist.twist.linear.x = 0.7
    until_answered(probe, lambda: (imu_pub.publish(imu), odom_pub.publish(odom)), twists, "twist")
    # Inputs sent no more: the timer acts on the newest, again and again (its rate is a figure of
    # the loaded machine; that it ticks with no new input is the behaviour).
    answered = len(twists)
    probe.spin_until(lambda: len(twists) >= answered + 10, 30, "ten more twists with no new input")
    assert len({t.angular.z for _, t in twists[answered:]}) == 1
    policy = Policy.load(ckpt)
    normalised = policy.normalised_action(np.array([0.3, -0.2, 0.1, 0.7], dtype=np.float32))
    expected = 0.5 * np.clip(normalised, -1, 1)  # scaled to the file's bounds, not the actor's +-3
    assert twists[-1][1].angular.z == pytest.approx(float(expected[0]), abs=1e-6)
    assert twists[-1][1].linear.x == 0.0


def joint_state(slider: float) -> JointState:
    """InvertedPendulum's joints with the cart at `slider`."""
    return JointState(name=["slider", "hinge"], position=[slider, 0.05], velocity=[0.0, 0.2])


def test_commands_stay_in_the_local_bounds_and_an_actors_nan_is_never_sent(tmp_path, ros):
    # The interface's low/high (+-0.5) are tighter than the actor's (+-3): commands within them; an
    # actor message whose metadata claims +-1e9 is refused; a state the actor answers with NaN sends nothing.
    plain = make_checkpoint(tmp_path / "plain.safetensors", "InvertedPendulum-v5", seed=6)
    ckpt = nan_prone(plain, tmp_path / "actor.safetensors")  # NaN where the cart is at >= 2
    interface = interface_for_env("InvertedPendulum-v5")
    tight = dataclasses.replace(interface, action=dataclasses.replace(interface.action, low=(-0.5,), high=(0.5,)))
    node = ros.node("policy_node", {
        "checkpoint": str(ckpt), "interface": write_yaml(tmp_path / "i.yaml", dump_interface(tight)),
        "actor_topic": "actors", "diagnostics_period": 0.2, "stats_file": str(tmp_path / "policy.json")})
    probe = ros.probe()
    js_pub = probe.node.create_publisher(JointState, "joint_states", 10)
    commands = probe.record(Float64MultiArray, "forward_command_controller/commands")
    reports = probe.record(DiagnosticArray, "/diagnostics")
    policy = Policy.load(ckpt)

    def command_for(slider: float) -> list[float]:  # the actor's [-1, 1] scaled to the interface's +-0.5
        return (0.5 * policy.normalised_action(np.array([slider, 0.05, 0.0, 0.2], np.float32))).tolist()

    until_answered(probe, lambda: js_pub.publish(joint_state(0.0)), commands, "command")
    assert commands[-1][1].data.tolist() == pytest.approx(command_for(0.0), abs=1e-6)
    count = len(commands)
    js_pub.publish(joint_state(5.0))
    probe.spin_until(lambda: skipped(reports, "non_finite_action") == 1, 15, "the NaN action counted")
    wide = with_bounds(plain, tmp_path / "wide.safetensors", [-1e9], [1e9])
    probe.node.create_publisher(PolicyMessage, "actors", loop_qos.ACTOR_QOS).publish(policy_message(wide, 2))
    probe.spin_until(lambda: policy_count(reports, "actors_refused") == 1, 30, "the actor with other bounds refused")
    assert len(commands) == count, "the NaN action was sent"
    js_pub.publish(joint_state(-0.3))
    wait_for_new(probe, commands, count, "a command after the refusal")
    assert commands[-1][1].data.tolist() == pytest.approx(command_for(-0.3), abs=1e-6)
    assert all(abs(value) <= 0.5 for _, command in commands for value in command.data)
    assert node.stop() == 0, node.log()
    stats = read_json(tmp_path / "policy.json")
    assert stats["skipped"].get("non_finite_action") == 1 and stats["actors_refused"] == 1, stats
    assert stats["policy_version"] == 1
    log = node.log()
    assert "new actor has action bounds low [-1e+09] high [1e+09]; the running one has low [-3] high [3]" in log
    assert "gave the action [nan]" in log and "Traceback" not in log


def test_bad_interface_files_exit_with_one_line(tmp_path, ros):
    ckpt = make_checkpoint(tmp_path / "actor.safetensors", "InvertedPendulum-v5")
    good_source = {"topic": "joint_states", "type": "sensor_msgs/msg/JointState", "joints": ["slider", "hinge"]}
    action = {"topic": "cmd", "type": "std_msgs/msg/Float64MultiArray"}
    cases = [
        ("observation: [unclosed\n", "not YAML"),
        ({"observation": [{**good_source, "type": "sensor_msgs/msg/JointStat"}], "action": action},
         "unknown message type 'sensor_msgs/msg/JointStat'"),
        ({"observation": [{"topic": "imu", "type": "sensor_msgs/msg/Imu", "field": "spin"}], "action": action},
         "Imu has no field 'spin'"),
        ({"observation": [good_source], "action": action}, "= 2 values; the actor expects 4"),
    ]
    procs = [ros.node("policy_node", {
        "checkpoint": str(ckpt), "interface": write_yaml(tmp_path / f"bad{i}.yaml", data)})
        for i, (data, _) in enumerate(cases)]
    procs.append(ros.node("sim_node", {"env_id": "Pendulum-v1", "interface": "ros2_control"}))
    texts = [text for _, text in cases] + ["not a MuJoCo env: interface ros2_control needs joints"]
    for proc, text in zip(procs, texts):
        assert proc.wait(60) == 2, proc.log()
        assert text in proc.log() and "Traceback" not in proc.log(), proc.log()


def run_loop(ros: RosProcesses, tmp_path, domain: int, name: str, ckpt,
             ros2_control: bool) -> tuple[NodeProcess, NodeProcess]:
    sim_params = {"env_id": "InvertedPendulum-v5", "mode": "lockstep", "max_steps": 150, "action_timeout": 2.0,
                  "seed": 4, "stats_file": str(tmp_path / f"{name}.json")}
    policy_params = {"checkpoint": str(ckpt)}
    if ros2_control:
        sim_params["interface"] = "ros2_control"
        policy_params["interface"] = write_yaml(tmp_path / "ip.yaml", dump_interface(
            interface_for_env("InvertedPendulum-v5")))
    sim = ros.node("sim_node", sim_params, domain=domain)
    return sim, ros.node("policy_node", policy_params, domain=domain)


def test_the_ros2_control_loop_steps_as_the_ddpg_ros_msgs_loop_does(tmp_path, ros):
    # The same actor and seed through sim_node's two faces, lockstep: the same episodes.
    ckpt = make_checkpoint(tmp_path / "actor.safetensors", "InvertedPendulum-v5", seed=5)
    loops = [run_loop(ros, tmp_path, new_domain(), name, ckpt, ros2_control)
             for name, ros2_control in (("msgs", False), ("ros2_control", True))]
    for sim, _ in loops:
        assert sim.wait(120) == 0, sim.log()
    msgs, ros2_control = read_json(tmp_path / "msgs.json"), read_json(tmp_path / "ros2_control.json")
    assert ros2_control["steps"] == msgs["steps"] == 150
    assert ros2_control["deadline_misses"] == 0 and msgs["deadline_misses"] == 0
    assert len(ros2_control["episode_returns"]) > 3  # an untrained actor drops the pole often
    assert ros2_control["episode_returns"] == msgs["episode_returns"]
    assert ros2_control["latency_ms"]["count"] >= 150
    assert "subscribes to '/joint_states' and publishes '/forward_command_controller/commands'" in loops[1][0].log()


def set_string_parameter(probe: Probe, node: str, name: str, value: str) -> bool:
    """Whether `node` took `value` for its string parameter `name`."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    parameter = Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value))
    request = SetParameters.Request(parameters=[parameter])
    return probe.call(SetParameters, f"{node}/set_parameters", request=request).results[0].successful


def assert_only_the_managed_node_is_a_lifecycle_node(probe: Probe) -> None:
    """/policy_node (managed) has the lifecycle services and transition_event publisher (rcl
    makes it with the state machine); /plain/policy_node has a plain node's services only."""
    # Once discovered: on a loaded machine the unmanaged node's services may show up later.
    probe.spin_until(lambda: "/plain/policy_node/reload" in dict(probe.node.get_service_names_and_types()),
                     30, "the unmanaged policy_node's services")
    services = dict(probe.node.get_service_names_and_types())
    assert "/policy_node/change_state" in services and "/plain/policy_node/change_state" not in services
    topics = dict(probe.node.get_topic_names_and_types())
    assert "/policy_node/transition_event" in topics and "/plain/policy_node/transition_event" not in topics


def test_a_managed_policy_commands_only_while_active_and_leaves_a_safe_command(tmp_path, ros):
    from lifecycle_msgs.msg import Transition

    ckpt = make_checkpoint(tmp_path / "actor.safetensors", "InvertedPendulum-v5")
    interface = write_yaml(tmp_path / "i.yaml", dump_interface(interface_for_env("InvertedPendulum-v5")))
    node = ros.node("policy_node", {"checkpoint": str(ckpt), "interface": interface,
                                    "managed": True, "safe_command": "zero"})
    ros.node("policy_node", {"checkpoint": str(ckpt), "interface": interface}, namespace="/plain")
    probe = ros.probe()
    lifecycle = Lifecycle(probe, "/policy_node")
    js_pub = probe.node.create_publisher(JointState, "joint_states", 10)
    commands = probe.record(Float64MultiArray, "forward_command_controller/commands")

    def states_for(seconds: float) -> None:  # joint_states at 20 Hz, as a robot sends them
        for _ in range(int(seconds * 20)):
            js_pub.publish(JointState(name=["slider", "hinge"], position=[0.1, 0.05], velocity=[0.0, 0.2]))
            probe.spin_for(0.05)

    assert lifecycle.state() == "unconfigured"
    states_for(0.5)
    assert lifecycle.change(Transition.TRANSITION_CONFIGURE) and lifecycle.state() == "inactive"
    states_for(0.5)
    assert not commands, "commands before activate"
    assert lifecycle.change(Transition.TRANSITION_ACTIVATE) and lifecycle.state() == "active"
    probe.spin_until(lambda: (states_for(0.1), len(commands) >= 5)[1], 20, "commands while active")
    assert all(c.data[0] != 0.0 for _, c in commands)
    assert lifecycle.change(Transition.TRANSITION_DEACTIVATE) and lifecycle.state() == "inactive"
    probe.spin_for(0.3)
    n = len(commands)
    assert commands[-1][1].data.tolist() == [0.0]  # the one safe command
    states_for(0.5)
    assert len(commands) == n, "commands after deactivate"
    assert lifecycle.change(Transition.TRANSITION_CLEANUP) and lifecycle.state() == "unconfigured"
    # Configure fails on a missing checkpoint: the node stays unconfigured and running.
    assert set_string_parameter(probe, "/policy_node", "checkpoint", str(tmp_path / "missing.safetensors"))
    assert not lifecycle.change(Transition.TRANSITION_CONFIGURE) and lifecycle.state() == "unconfigured"
    assert_only_the_managed_node_is_a_lifecycle_node(probe)
    assert node.stop() == 0, node.log()
    log = node.log()
    assert "configure failed, staying unconfigured" in log and "cannot read checkpoint" in log
    assert "inactive: sent one zero command [0.0]" in log and "Traceback" not in log
