"""`trainer bags --interface`: a robot's log of standard topics (JointState in, Float64MultiArray
commands out), written by another library (rosbags), with a reward function or a reward topic;
and the ready-made rewards against the envs' own."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from conftest import run_trainer as run_trainer_in_process
from ddpg_ros.envs import make_env
from ddpg_ros.joints import MujocoJoints
from ddpg_ros.interface.for_env import interface_for_env
from ddpg_ros.interface.file import dump_interface
from trainer import rewards
from trainer.robot_logs import LogReadOptions, RobotLogIngestor

ENV = "InvertedPendulum-v5"  # 4 joint values in, 1 command out: small and fast
PERIOD_NS = 20_000_000       # 50 Hz, as the robot logged it


def rosbags_store():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def random_commands(obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(-0.5, 0.5, size=1)


# A hand-tuned balancing controller on (cart position, pole angle, their velocities): it holds the
# pole for all 1000 steps; with noise of std 1 on its command it falls after 33 steps on average.
BALANCING_GAINS = np.array([0.5, 5.0, 1.0, 1.0])


def noisy_controller(obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return np.clip(BALANCING_GAINS @ obs + rng.normal(0.0, 1.0), -3.0, 3.0).reshape(1)


def robot_rollout(episodes: int, steps: int, seed: int = 0, behaviour=random_commands):
    """(time ns, joint names, positions, velocities, command, env obs) per step of a real
    rollout of `behaviour`, episodes one second apart (the robot was reset by hand)."""
    env = make_env(ENV, seed=seed)
    joints = MujocoJoints.of_env(env)
    rng = np.random.default_rng(seed)
    rows, now = [], 1_000_000_000
    for _ in range(episodes):
        obs, _ = env.reset(seed=int(rng.integers(1 << 30)))
        for _ in range(steps):
            action = behaviour(obs, rng)
            rows.append((now, list(joints.names), joints.positions(), joints.velocities(), action, obs.copy()))
            obs, reward, terminated, truncated, _ = env.step(action)
            now += PERIOD_NS
            if terminated:
                break
        rows.append((now, list(joints.names), joints.positions(), joints.velocities(), None, obs.copy()))
        now += 1_000_000_000
    env.close()
    return rows


def write_robot_bag(path, rows, reward_topic=False, extra=(), rewards: dict[int, float] | None = None):
    """joint_states and forward_command_controller/commands as ros2_control publishes them, by rosbags;
    with `reward_topic`, 0.5 on /reward after each command (`rewards[i]` after row i's)."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = rosbags_store()
    types = store.types
    Header, Time = types["std_msgs/msg/Header"], types["builtin_interfaces/msg/Time"]
    JointState, Array = types["sensor_msgs/msg/JointState"], types["std_msgs/msg/Float64MultiArray"]
    Layout, Float64 = types["std_msgs/msg/MultiArrayLayout"], types["std_msgs/msg/Float64"]
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        js = writer.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=store)
        cmd = writer.add_connection("/forward_command_controller/commands", "std_msgs/msg/Float64MultiArray",
                                    typestore=store)
        rew = writer.add_connection("/reward", "std_msgs/msg/Float64", typestore=store) if reward_topic else None
        for i, (now, names, positions, velocities, action, _) in enumerate(rows):
            order = names[::-1]  # the robot lists its joints in its own order
            by_name = dict(zip(names, zip(positions, velocities)))
            msg = JointState(header=Header(stamp=Time(sec=now // 10**9, nanosec=now % 10**9), frame_id=""),
                             name=order, position=np.array([by_name[n][0] for n in order]),
                             velocity=np.array([by_name[n][1] for n in order]), effort=np.array([], float))
            writer.write(js, now, store.serialize_cdr(msg, "sensor_msgs/msg/JointState"))
            if action is not None:
                command = Array(layout=Layout(dim=[], data_offset=0), data=np.asarray(action, float))
                writer.write(cmd, now + 1_000_000, store.serialize_cdr(command, "std_msgs/msg/Float64MultiArray"))
                if rew is not None:
                    reward = Float64(data=(rewards or {}).get(i, 0.5))
                    writer.write(rew, now + PERIOD_NS - 1000, store.serialize_cdr(reward, "std_msgs/msg/Float64"))
        connections = {"/joint_states": js}
        for topic, type_name, time_ns, message in extra:
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, type_name, typestore=store)
            writer.write(connections[topic], time_ns, store.serialize_cdr(message, type_name))


@pytest.fixture(scope="module")
def interface_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("iface") / "ip.yaml"
    text = dump_interface(interface_for_env(ENV)).replace("joint_states", "/joint_states").replace(
        "forward_command_controller/commands", "/forward_command_controller/commands")
    path.write_text(text)
    return path


def ingest(bag, interface_file, **kw):
    from ddpg_ros.interface.file import load_interface

    ingestor = RobotLogIngestor([bag], LogReadOptions(load_interface(interface_file), **kw), act_dim=1)
    return ingestor.poll(), ingestor.stats


def test_transitions_are_the_envs_steps_with_its_reward(tmp_path, interface_file):
    rows = robot_rollout(episodes=3, steps=40)
    write_robot_bag(tmp_path / "bag", rows)
    transitions, stats = ingest(tmp_path / "bag", interface_file, reward="trainer.rewards:inverted_pendulum")
    # A transition from each command to the next: the last command of an episode has none after it.
    commanded = [(r[5], r[4]) for r, after in zip(rows, rows[1:]) if r[4] is not None and after[4] is not None]
    assert len(transitions) == len(commanded) == stats.transitions and stats.episodes == 3
    np.testing.assert_allclose(transitions.obs, np.array([o for o, _ in commanded]), atol=1e-6)
    np.testing.assert_allclose(transitions.actions[:, 0], [a[0] for _, a in commanded], atol=1e-7)
    np.testing.assert_allclose(transitions.next_obs[:-1][transitions.episode[:-1] == transitions.episode[1:]],
                               transitions.obs[1:][transitions.episode[:-1] == transitions.episode[1:]])
    assert set(transitions.rewards.tolist()) <= {0.0, 1.0}
    assert transitions.terminated.sum() == sum(1 for t in transitions.rewards if t == 0.0)
    assert len(set(transitions.episode.tolist())) == 3  # the one-second pauses end episodes
    assert not stats.skipped


def test_a_reward_topic_and_bad_messages_inside_good_data(tmp_path, interface_file):
    store = rosbags_store()
    JointState, Header, Time = (store.types[t] for t in ("sensor_msgs/msg/JointState", "std_msgs/msg/Header",
                                                         "builtin_interfaces/msg/Time"))
    rows = robot_rollout(episodes=1, steps=30)
    t_bad = rows[10][0] + 500_000  # right after a joint_states, before its command
    bad = JointState(header=Header(stamp=Time(sec=0, nanosec=0), frame_id=""), name=["slider"],
                     position=np.array([0.0]), velocity=np.array([0.0]), effort=np.array([], float))
    write_robot_bag(tmp_path / "bag", rows, reward_topic=True,
                    extra=[("/joint_states", "sensor_msgs/msg/JointState", t_bad, bad)])
    transitions, stats = ingest(tmp_path / "bag", interface_file, reward_topic="/reward")
    assert stats.skipped == {"missing_joint": 1}  # the command after it had no usable observation
    assert set(transitions.rewards.tolist()) == {0.5}
    commanded = sum(1 for r in rows if r[4] is not None)
    # One episode's commands make commanded - 1 transitions; the bad step breaks the chain: two fewer.
    assert len(transitions) == commanded - 1 - 2


def test_transitions_with_nan_inf_or_extreme_values_are_dropped_and_counted(tmp_path, interface_file):
    rows = robot_rollout(episodes=1, steps=40, seed=2, behaviour=noisy_controller)  # 40 commands, none terminal
    now, names, positions, velocities, action, obs = rows[25]
    rows[25] = (now, names, np.array([1e30, positions[1]]), velocities, action, obs)  # a cart 1e30 m away
    write_robot_bag(tmp_path / "bag", rows, reward_topic=True, rewards={5: math.nan, 12: -math.inf, 20: 1e12})
    transitions, stats = ingest(tmp_path / "bag", interface_file, reward_topic="/reward")
    # Three rewards spoil the transition they end, the state the two it starts and ends.
    assert stats.skipped == {"unusable_values": 5} and stats.transitions == len(transitions)
    commanded = sum(1 for r in rows if r[4] is not None)
    assert len(transitions) == commanded - 1 - 5 and set(transitions.rewards.tolist()) == {0.5}
    assert np.all(np.abs(transitions.obs) < 1e9) and np.all(np.abs(transitions.next_obs) < 1e9)
    assert "skipped {'unusable_values': 5}" in stats.summary()


def run_trainer(tmp_path, *args, updates: int = 60, batch_size: int = 32):
    return run_trainer_in_process("bags", *map(str, args), "--env", ENV, "--updates", str(updates),
                                  "--batch-size", str(batch_size), "--learning-starts", str(batch_size),
                                  "--no-progress", "--out", str(tmp_path / "out"), "--export-every", "30")


def test_td3_bc_learns_from_a_small_robot_log_beyond_its_behaviour(tmp_path, interface_file):
    """40 episodes (1337 transitions) of a noisy balancing controller, with the reward function:
    TD3+BC's actor balances far longer than the controller that made the log, and than random
    actions. Measured: 1000 (every episode to the time limit) at seeds 0..3 after 1000 updates;
    the controller 33, random 5 (90 after 2000 updates at seed 0, still beyond both)."""
    from ddpg_ros.ddpg.checkpoint import load_policy
    from ddpg_ros.ddpg.policy import Policy
    from ddpg_ros.envs import env_for_actor
    from trainer.evaluation import episode_returns, random_policy_return

    rows = robot_rollout(episodes=40, steps=1000, behaviour=noisy_controller)
    write_robot_bag(tmp_path / "bag", rows)
    out = run_trainer(tmp_path, tmp_path / "bag", "--interface", interface_file,
                      "--reward", "trainer.rewards:inverted_pendulum", "--algo", "td3", "--bc-alpha", "2.5",
                      "--normalize-observations", updates=1000, batch_size=256)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "transitions in 40 episodes" in out.stdout and "observations normalised" in out.stdout
    actor, meta = load_policy(tmp_path / "out" / "actor.safetensors")
    assert meta.config.algo == "td3" and meta.config.bc_alpha == 2.5
    # The dataset's statistics travel with the actor (policy_node, trainer eval and ONNX apply them).
    states = np.array([r[5] for r in rows if r[4] is not None])
    np.testing.assert_allclose(actor.obs_scale.mean.numpy(), states.mean(axis=0), atol=1e-2)
    # The same ten seeds for the learnt actor and for the behaviour that logged the data.
    env = make_env(ENV)
    rng = np.random.default_rng(0)
    behaviour = episode_returns(env, lambda obs: noisy_controller(obs, rng), range(10)).mean()
    learned = episode_returns(env_for_actor(env, meta.config), Policy.load(tmp_path / "out" / "actor.safetensors"),
                              range(10)).mean()
    random_return = random_policy_return(ENV)
    assert learned >= 2 * behaviour and learned >= random_return + 50, (learned, behaviour, random_return)


def test_bad_logs_and_rewards_exit_2_and_write_nothing(tmp_path, interface_file):
    write_robot_bag(tmp_path / "bag", robot_rollout(episodes=2, steps=30))
    (tmp_path / "r.py").write_text(
        "import math\n"
        "def raises(o, a, n): raise KeyError('torque')\n"
        "def vector(o, a, n): return [1.0, 2.0]\n"
        "def nan(o, a, n): return math.nan\n")
    (tmp_path / "broken.py").write_text("import no_such_module\n")
    needs_imu = tmp_path / "imu.yaml"
    data = yaml.safe_load(interface_file.read_text())
    data["observation"] = [{"topic": "/imu", "type": "sensor_msgs/msg/Imu", "fields": ["angular_velocity.x"]},
                           *data["observation"]]
    data["observation"][-1]["joints"] = data["observation"][-1]["joints"][:1]
    needs_imu.write_text(yaml.safe_dump(data))
    cases = [
        (["--interface", needs_imu, "--reward", "trainer.rewards:inverted_pendulum"], "no messages on /imu"),
        (["--interface", interface_file, "--reward", f"{tmp_path / 'broken.py'}:f"], "No module named 'no_such_module'"),
        (["--interface", interface_file, "--reward", "trainer.rewards:no_such"], "has no function 'no_such'"),
        (["--interface", interface_file, "--reward", f"{tmp_path / 'r.py'}:raises"], "raised KeyError: 'torque'"),
        (["--interface", interface_file, "--reward", f"{tmp_path / 'r.py'}:vector"], "returned [1.0, 2.0]"),
        (["--interface", interface_file, "--reward", f"{tmp_path / 'r.py'}:nan"], "returned nan"),
        (["--interface", interface_file, "--reward-topic", "/joint_states"], "not one of std_msgs/msg/Float64"),
        (["--interface", interface_file], "needs a reward"),
    ]
    for args, text in cases:
        out = run_trainer(tmp_path, tmp_path / "bag", *args)
        assert out.returncode == 2 and text in out.stderr, (args, out.stdout + out.stderr)
        assert "Traceback" not in out.stderr and not (tmp_path / "out").exists()


@pytest.mark.parametrize("env_id, reward, tolerance", [
    ("InvertedPendulum-v5", rewards.inverted_pendulum, 0.0),
    ("Hopper-v5", rewards.hopper, 0.1),     # measured: mean |error| 0.002, max 0.04 on random actions
    ("Walker2d-v5", rewards.walker2d, 0.2),  # 0.008, max 0.10
    ("HalfCheetah-v5", rewards.half_cheetah, 1.0),  # 0.15, max 0.74: dt is 0.05 s, the velocity varies in it
])
def test_ready_made_rewards_give_the_envs_reward(env_id, reward, tolerance):
    env = make_env(env_id, seed=1)
    obs, _ = env.reset(seed=1)
    ours, theirs, ours_terminated, theirs_terminated = [], [], [], []
    for _ in range(600):
        action = env.action_space.sample()
        next_obs, r, terminated, truncated, _ = env.step(action)
        result = reward(obs, action, next_obs)
        value, done = result if isinstance(result, tuple) else (result, False)
        ours.append(value), theirs.append(r), ours_terminated.append(done), theirs_terminated.append(terminated)
        obs = next_obs
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()
    errors = np.abs(np.array(ours) - np.array(theirs))
    assert errors.max() <= tolerance + 1e-9, errors.max()
    assert np.corrcoef(ours, theirs)[0, 1] > 0.95 or tolerance == 0.0
    assert ours_terminated == theirs_terminated
    assert math.isfinite(float(np.mean(ours)))


def test_episode_gap_and_episode_topic_end_episodes(tmp_path, interface_file):
    """The log: 6 episodes of 7 commands at 50 Hz, one second apart (36
    transitions: a batch of run_trainer's 32 fits), and a /reset message
    between the 5th and 6th command of the first. The default gap (5 periods, 100 ms) ends an
    episode at each pause; --episode-gap 2 (s) bridges all five, a transition each;
    --episode-topic /reset also ends one at the message, one transition fewer."""
    store = rosbags_store()
    rows = robot_rollout(episodes=6, steps=7)  # at 9 steps one of 4 terminates
    commands = [r[0] for r in rows if r[4] is not None]
    assert len(commands) == 42  # no episode terminated: only the pause and the topic end them
    reset = ("/reset", "std_msgs/msg/Empty", commands[5] - PERIOD_NS // 2, store.types["std_msgs/msg/Empty"]())
    write_robot_bag(tmp_path / "bag", rows, extra=[reset])
    reward = ["--interface", interface_file, "--reward", "trainer.rewards:inverted_pendulum", "--overwrite"]
    for options, transitions, episodes in [([], 36, 6), (["--episode-gap", "2"], 41, 1),
                                           (["--episode-topic", "/reset"], 35, 7),
                                           (["--episode-gap", "2", "--episode-topic", "/reset"], 40, 2)]:
        out = run_trainer(tmp_path, tmp_path / "bag", *reward, *options)
        assert out.returncode == 0, out.stdout + out.stderr
        assert f"; {transitions} transitions in {episodes} episodes;" in out.stdout, (options, out.stdout)
