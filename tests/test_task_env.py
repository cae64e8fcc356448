"""ddpg_ros.task (task_file, layout, env) and the task parts of ddpg_ros.envs against MuJoCo
itself: small MJCF models written into tmp_path, and every value the env gives compared with
the same model loaded by mujoco.MjModel.from_xml_path and stepped by hand. In-process, no ROS."""

from __future__ import annotations

import importlib
import logging
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest
import yaml

from ddpg_ros.envs import env_identity, make_env, same_env, task_change
from ddpg_ros.reward_function import load_reward
from ddpg_ros.task.env import current_digest
from ddpg_ros.task.task_file import TaskError

# A free-floating ball first (its joint takes qpos 0-6 and qvel 0-5), then a slider carrying two
# hinges: joint index, qpos address and qvel address all differ for the arm's joints (slider:
# joint 1, qpos 7, qvel 6). The sensors are listed with the 1-value one first, so that a task
# naming them in another order reads them at their sensordata addresses, not by position.
ARM_XML = """<mujoco model="arm">
  <option timestep="{timestep}"/>
  <default><geom contype="0" conaffinity="0"/></default>
  <worldbody>
    <body name="ball" pos="0 0 1"><freejoint name="ball_free"/><geom type="sphere" size="0.1" mass="0.5"/></body>
    <body name="base">
      <joint name="slider" type="slide" axis="1 0 0" ref="0.3" damping="0.5"/>
      <geom type="box" size="0.1 0.1 0.05" mass="1"/>
      <body name="upper" pos="0 0 0.05">
        <joint name="hinge_a" type="hinge" axis="0 1 0" damping="0.05"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.4" size="0.02" mass="0.2"/>
        <body name="lower" pos="0 0 0.4">
          <joint name="hinge_b" type="hinge" axis="1 0 0" damping="0.05"/>
          <geom type="capsule" fromto="0 0 0 0 0 0.3" size="0.02" mass="0.1"/>
          <site name="tip" pos="0 0 0.3"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="push" joint="slider" gear="5" ctrllimited="true" ctrlrange="-2 3"/>
    <motor name="turn_a" joint="hinge_a" gear="1" ctrllimited="true" ctrlrange="-1 1"/>
    <motor name="turn_b" joint="hinge_b" gear="1" ctrllimited="true" ctrlrange="-0.5 0.5"/>
  </actuator>
  <sensor>
    <jointvel name="hinge_b_speed" joint="hinge_b"/>
    <framepos name="tip_position" objtype="site" objname="tip"/>
    <accelerometer name="tip_accel" site="tip"/>
  </sensor>
</mujoco>
"""
ACTUATORS = ("push", "turn_a", "turn_b")  # model order

# Out of model order on purpose: sensors before joints, velocities before positions, the dim-3
# sensor before the dim-1 one, joints in neither model nor alphabetical order.
OBSERVATION = [
    {"sensors": ["tip_position", "hinge_b_speed"]},
    {"joints": ["hinge_b", "slider"], "field": "velocity"},
    {"joints": ["hinge_a", "slider", "hinge_b"], "field": "position"},
    {"sensors": ["tip_accel"]},
]

REWARD_PY = """import numpy as np


def shaped(obs, action, next_obs):
    return -float(np.sum(np.square(next_obs - obs))) - 0.1 * float(np.sum(np.square(action)))


def stop_when_pushed(obs, action, next_obs):
    return 1.0, bool(action[0] > 0.5)
"""


def write_task(folder: Path, name: str = "task.yaml", timestep: float = 0.002, **keys) -> Path:
    """The arm model, the reward file and a task file naming them in `folder`; `keys` replace the task's."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "arm.xml").write_text(ARM_XML.format(timestep=timestep))
    (folder / "reward.py").write_text(REWARD_PY)
    task = {"model": "arm.xml", "control_period": 0.02, "observation": OBSERVATION,
            "reward": "reward.py:shaped", "episode_steps": 50, **keys}
    (folder / name).write_text(yaml.safe_dump(task))
    return folder / name


def step_by_hand(model: mujoco.MjModel, data: mujoco.MjData, ctrl_by_name: dict[str, float],
                 frame_skip: int) -> None:
    """One action as the task describes it: these actuators' ctrl (the rest 0), frame_skip steps, then mj_forward."""
    data.ctrl[:] = 0.0
    for name, value in ctrl_by_name.items():
        data.actuator(name).ctrl = value
    for _ in range(frame_skip):
        mujoco.mj_step(model, data)
    mujoco.mj_forward(model, data)


def observed_by_name(data: mujoco.MjData, observation: list[dict]) -> np.ndarray:
    """The task's observation read through MuJoCo's named accessors (not the layout's addresses)."""
    values = []
    for entry in observation:
        for name in entry.get("sensors", []):
            values.append(data.sensor(name).data)
        for name in entry.get("joints", []):
            joint = data.joint(name)
            values.append(joint.qpos if entry["field"] == "position" else joint.qvel)
    return np.concatenate(values)


def hand_model_at(task_env, model_path: Path) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """The model loaded afresh by MuJoCo and put in the env's present state (qpos, qvel), evaluated."""
    model = mujoco.MjModel.from_xml_path(str(model_path))
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:] = task_env.data.qpos, task_env.data.qvel
    mujoco.mj_forward(model, data)
    return model, data


# --- the observation ---------------------------------------------------------------------------------


def test_observation_equals_mujoco_stepped_by_hand(tmp_path):
    env = make_env(str(write_task(tmp_path, reset={"noise": 0.1})))
    task_env = env.unwrapped
    obs, _ = env.reset(seed=3)
    model, data = hand_model_at(task_env, tmp_path / "arm.xml")
    # the arm's joints are not where their index would put them: the free joint comes first
    assert (model.jnt_qposadr[model.joint("slider").id], model.jnt_dofadr[model.joint("slider").id]) == (7, 6)
    assert list(model.sensor_dim) == [1, 3, 3]
    assert obs.shape == (3 + 1 + 2 + 3 + 3,)
    assert np.array_equal(obs, observed_by_name(data, OBSERVATION))
    for action in ([1.0, 0.5, -0.2], [-2.0, -1.0, 0.5], [3.0, 0.25, 0.0]):
        obs, *_ = env.step(np.array(action))
        step_by_hand(model, data, dict(zip(ACTUATORS, action)), frame_skip=10)
        assert np.array_equal(obs, observed_by_name(data, OBSERVATION))
    assert np.array_equal(task_env.data.qpos, data.qpos)  # the ball fell as MuJoCo's did
    assert not np.allclose(obs, env.reset(seed=3)[0])    # the steps moved the arm: the check compared something


# --- the frame skip ----------------------------------------------------------------------------------


@pytest.mark.parametrize("timestep, control_period, frame_skip", [
    (0.002, 0.02, 10),    # the example (exactly 10.0 in floating point)
    (0.002, 0.086, 43),   # 0.086 / 0.002 is 42.99999999999999 in floating point: int() would say 42
    (0.005, 0.035, 7),    # 7.000000000000001
    (0.005, 0.005, 1),
])
def test_one_action_lasts_control_period_over_timestep_model_steps(tmp_path, timestep, control_period, frame_skip):
    env = make_env(str(write_task(tmp_path, timestep=timestep, control_period=control_period)))
    task_env = env.unwrapped
    assert task_env.frame_skip == frame_skip
    assert task_env.dt == pytest.approx(control_period, rel=1e-12)
    env.reset(seed=0)
    model, data = hand_model_at(task_env, tmp_path / "arm.xml")
    env.step(np.zeros(3))
    step_by_hand(model, data, {}, frame_skip)
    assert task_env.data.time == data.time == pytest.approx(control_period, rel=1e-12)


@pytest.mark.parametrize("control_period", [0.015, 0.0201, 0.001])  # 7.5, 10.05 and 0.5 timesteps of 2 ms
def test_a_control_period_that_is_not_whole_timesteps_is_refused(tmp_path, control_period):
    with pytest.raises(TaskError, match=r"control_period: .* not a whole number of the model's timesteps"):
        make_env(str(write_task(tmp_path, control_period=control_period)))


# --- the action --------------------------------------------------------------------------------------


def ctrl_now(task_env) -> dict[str, float]:
    """Each actuator's ctrl as the env left it in MuJoCo's data."""
    return {name: float(task_env.data.actuator(name).ctrl[0]) for name in ACTUATORS}


def test_the_action_drives_the_named_actuators_in_the_tasks_order_within_their_ctrlrange(tmp_path):
    env = make_env(str(write_task(tmp_path, action={"actuators": ["turn_b", "push"]})))
    assert env.action_space.shape == (2,)
    assert env.action_space.low.tolist() == [-0.5, -2.0] and env.action_space.high.tolist() == [0.5, 3.0]
    env.reset(seed=0)
    env.step(np.array([0.25, -1.5]))
    assert ctrl_now(env.unwrapped) == {"push": -1.5, "turn_a": 0.0, "turn_b": 0.25}
    env.step(np.array([9.0, -9.0]))  # outside both bounds
    assert ctrl_now(env.unwrapped) == {"push": -2.0, "turn_a": 0.0, "turn_b": 0.5}


def test_without_an_action_key_every_actuator_is_driven_in_model_order(tmp_path):
    env = make_env(str(write_task(tmp_path)))
    assert env.action_space.low.tolist() == [-2.0, -1.0, -0.5] and env.action_space.high.tolist() == [3.0, 1.0, 0.5]
    env.reset(seed=0)
    env.step(np.array([2.5, -0.75, 0.125]))
    assert ctrl_now(env.unwrapped) == {"push": 2.5, "turn_a": -0.75, "turn_b": 0.125}


# --- the reset ---------------------------------------------------------------------------------------


def reset_states(env, seeds) -> tuple[np.ndarray, np.ndarray]:
    """(qpos, qvel) the env starts each seed's episode at, one row per seed."""
    states = []
    for seed in seeds:
        env.reset(seed=seed)
        states.append((env.unwrapped.data.qpos.copy(), env.unwrapped.data.qvel.copy()))
    return np.array([q for q, _ in states]), np.array([v for _, v in states])


def test_reset_noise_is_uniform_within_its_half_width_on_every_qpos_and_qvel(tmp_path):
    noise = 0.05
    env = make_env(str(write_task(tmp_path, reset={"noise": noise})))
    model = mujoco.MjModel.from_xml_path(str(tmp_path / "arm.xml"))
    assert model.qpos0[:3].tolist() == [0, 0, 1] and model.qpos0[7] == 0.3  # not all zeros: offsets are from qpos0
    qpos, qvel = reset_states(env, range(200))
    for offsets in (qpos - model.qpos0, qvel):
        assert np.all(np.abs(offsets) <= noise)
        # 200 uniform draws span at least half the interval with probability 1 - 1e-56: spread on every value
        assert np.all(np.ptp(offsets, axis=0) > noise)


def test_a_reset_range_replaces_the_noise_for_that_joints_position(tmp_path):
    # the slider's qpos0 is 0.3: the range is where its position is drawn, not an offset from qpos0
    env = make_env(str(write_task(tmp_path, reset={"noise": 0.01, "joints": {"slider": [0.5, 0.7]}})))
    model = mujoco.MjModel.from_xml_path(str(tmp_path / "arm.xml"))
    qpos, qvel = reset_states(env, range(200))
    slider = model.jnt_qposadr[model.joint("slider").id]
    assert np.all((qpos[:, slider] >= 0.5) & (qpos[:, slider] <= 0.7)) and np.ptp(qpos[:, slider]) > 0.1
    others = np.delete(qpos - model.qpos0, slider, axis=1)
    assert np.all(np.abs(others) <= 0.01) and np.all(np.ptp(others, axis=0) > 0.01)
    assert np.all(np.abs(qvel) <= 0.01) and np.all(np.ptp(qvel, axis=0) > 0.01)  # its velocity keeps the noise


def test_seed_offset_shifts_the_seed_and_a_seed_gives_one_start(tmp_path):
    plain = make_env(str(write_task(tmp_path, reset={"noise": 0.1})))
    shifted = make_env(str(write_task(tmp_path, name="shifted.yaml", reset={"noise": 0.1}, seed_offset=3)))
    start = plain.reset(seed=8)[0]
    assert np.array_equal(shifted.reset(seed=5)[0], start)
    assert not np.array_equal(plain.reset(seed=5)[0], start)
    plain.step(plain.action_space.high)
    assert np.array_equal(plain.reset(seed=8)[0], start)   # same seed, same start, after an episode too
    assert np.array_equal(make_env(str(tmp_path / "task.yaml")).reset(seed=8)[0], start)  # and in another env


# --- <include> ---------------------------------------------------------------------------------------


def write_included_model(folder: Path) -> Path:
    """models/robot.xml including models/parts/arm.xml (the arm's body and motors); returns robot.xml."""
    (folder / "models" / "parts").mkdir(parents=True)
    (folder / "models" / "parts" / "arm.xml").write_text("""<mujoco>
  <worldbody><body name="arm"><joint name="swing" type="hinge" axis="0 1 0" damping="0.1"/>
    <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.02" mass="0.3"/></body></worldbody>
  <actuator><motor name="drive" joint="swing" ctrllimited="true" ctrlrange="-1 1"/></actuator>
</mujoco>
""")
    (folder / "models" / "robot.xml").write_text("""<mujoco model="robot">
  <option timestep="0.004"/>
  <include file="parts/arm.xml"/>
  <sensor><jointpos name="swing_angle" joint="swing"/></sensor>
</mujoco>
""")
    return folder / "models" / "robot.xml"


SWING_OBSERVATION = [{"joints": ["swing"], "field": "position"}, {"joints": ["swing"], "field": "velocity"},
                     {"sensors": ["swing_angle"]}]


def write_included_task(folder: Path) -> Path:
    """tasks/task.yaml (with its reward beside it) naming ../models/robot.xml."""
    (folder / "tasks").mkdir(parents=True)
    (folder / "tasks" / "reward.py").write_text(REWARD_PY)
    task = {"model": "../models/robot.xml", "control_period": 0.02, "reward": "reward.py:shaped",
            "observation": SWING_OBSERVATION, "episode_steps": 10, "reset": {"noise": 0.2}}
    (folder / "tasks" / "task.yaml").write_text(yaml.safe_dump(task))
    return folder / "tasks" / "task.yaml"


def test_a_models_include_resolves_as_mujoco_resolves_it_from_any_folder(tmp_path, monkeypatch):
    robot_xml, task_path = write_included_model(tmp_path), write_included_task(tmp_path)
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")  # neither the task's folder nor the model's
    env = make_env(str(Path("..") / "tasks" / "task.yaml"))
    assert env.unwrapped.task.path == task_path and env.unwrapped.frame_skip == 5
    env.reset(seed=1)
    model, data = hand_model_at(env.unwrapped, robot_xml)
    for action in (0.8, -0.3):
        obs, *_ = env.step(np.array([action]))
        step_by_hand(model, data, {"drive": action}, frame_skip=5)
        assert np.array_equal(obs, observed_by_name(data, SWING_OBSERVATION))


# --- the reward and the episode's end ----------------------------------------------------------------

RECORDING_REWARD_PY = """import numpy as np

CALLS = []


def record(obs, action, next_obs):
    CALLS.append((np.array(obs), np.array(action), np.array(next_obs)))
    return float(len(CALLS))
"""


@pytest.fixture
def recording_reward(tmp_path, monkeypatch):
    """An importable reward module (MODULE:FUNCTION) keeping every call's arrays in CALLS."""
    name = "task_env_recording_reward"
    (tmp_path / "modules").mkdir()
    (tmp_path / "modules" / f"{name}.py").write_text(RECORDING_REWARD_PY)
    monkeypatch.syspath_prepend(str(tmp_path / "modules"))
    yield importlib.import_module(name)  # the module the task's loader imports too
    sys.modules.pop(name, None)


def test_the_reward_gets_the_observations_and_the_clipped_action(tmp_path, recording_reward):
    env = make_env(str(write_task(tmp_path, reward="task_env_recording_reward:record", reset={"noise": 0.1},
                                  action={"actuators": ["turn_b", "push"]})))
    assert len(recording_reward.CALLS) == 1  # the probe at the model's initial state, before any episode
    recording_reward.CALLS.clear()
    returned, _ = env.reset(seed=0)
    for action, clipped in (([9.0, -9.0], [0.5, -2.0]), ([0.125, 2.5], [0.125, 2.5])):
        obs = returned.copy()
        returned[:] = 0.0  # a caller normalising in place: the reward still gets what the env observed
        returned, reward, *_ = env.step(np.array(action))
        seen_obs, seen_action, seen_next_obs = recording_reward.CALLS[-1]
        assert np.array_equal(seen_obs, obs) and np.array_equal(seen_next_obs, returned)
        assert seen_action.tolist() == clipped
        assert reward == len(recording_reward.CALLS)  # the function's own value
    assert len(recording_reward.CALLS) == 2


def test_a_reward_saying_terminated_ends_the_episode(tmp_path):
    env = make_env(str(write_task(tmp_path, reward="reward.py:stop_when_pushed")))
    env.reset(seed=0)
    assert env.step(np.array([0.5, 0.0, 0.0]))[1:4] == (1.0, False, False)
    assert env.step(np.array([0.75, 0.0, 0.0]))[1:4] == (1.0, True, False)


def test_trainer_bags_loads_the_tasks_reward_file_to_the_same_values(tmp_path, monkeypatch):
    import trainer.robot_logs

    assert trainer.robot_logs.load_reward is load_reward  # the loader `trainer bags --reward` calls
    env = make_env(str(write_task(tmp_path, reset={"noise": 0.1})))
    monkeypatch.chdir(tmp_path)
    bags_reward = load_reward("reward.py:shaped")  # as a user types `trainer bags --reward reward.py:shaped`
    obs, _ = env.reset(seed=2)
    rewards = []
    for action, clipped in (([5.0, 0.25, -0.9], [3.0, 0.25, -0.5]), ([-1.0, -0.5, 0.125], [-1.0, -0.5, 0.125])):
        next_obs, reward, *_ = env.step(np.array(action))
        assert reward == bags_reward(obs, np.array(clipped), next_obs)
        rewards.append(reward)
        obs = next_obs
    assert rewards[0] != rewards[1]


def test_episode_steps_truncates_the_episode(tmp_path):
    env = make_env(str(write_task(tmp_path, episode_steps=3)))
    env.reset(seed=0)
    assert [env.step(np.zeros(3))[2:4] for _ in range(3)] == [(False, False), (False, False), (False, True)]
    shorter = make_env(str(tmp_path / "task.yaml"), max_episode_steps=2)  # --max-episode-steps overrides it
    shorter.reset(seed=0)
    assert [shorter.step(np.zeros(3))[3] for _ in range(2)] == [False, True]


# 1e12 N on a 1e-6 kg speck: qacc 1e18, past MuJoCo's mjMAXVAL (1e10), so mj_step warns
# mjWARN_BADQACC and resets the state to qpos0.
BLOWUP_XML = """<mujoco model="blow-up">
  <option timestep="0.002"/>
  <worldbody><body name="speck"><joint name="rail" type="slide" axis="1 0 0"/>
    <geom type="sphere" size="0.01" mass="1e-6"/></body></worldbody>
  <actuator><motor name="kick" joint="rail" gear="1e12" ctrllimited="true" ctrlrange="-1 1"/></actuator>
</mujoco>
"""


def test_a_diverging_physics_ends_the_episode_truncated_with_one_warning(tmp_path, caplog):
    (tmp_path / "blowup.xml").write_text(BLOWUP_XML)
    model = mujoco.MjModel.from_xml_path(str(tmp_path / "blowup.xml"))
    data = mujoco.MjData(model)
    data.ctrl[:] = 1.0
    mujoco.mj_step(model, data)
    assert data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number == 1  # MuJoCo itself calls it unstable
    env = make_env(str(write_task(tmp_path, model="blowup.xml", observation=[
        {"joints": ["rail"], "field": "position"}, {"joints": ["rail"], "field": "velocity"}])))
    caplog.set_level(logging.WARNING, logger="ddpg_ros.task")
    for seed in (0, 1):  # and again in the next episode: the reset works and the check still counts
        env.reset(seed=seed)
        previous, _, *ends, _ = env.step(np.array([0.0]))
        assert ends == [False, False]
        obs, reward, terminated, truncated, info = env.step(np.array([1.0]))
        assert (terminated, truncated) == (False, True) and "diverged" in info
        assert np.array_equal(obs, previous)  # the last finite observation,
        previous[:] = np.nan                  # in an array of its own
        assert np.all(np.isfinite(obs))
        warnings = [record.getMessage() for record in caplog.records if record.levelno >= logging.WARNING]
        assert len(warnings) == seed + 1 and "the physics diverged" in warnings[-1]


# --- the digest and the env's identity in a checkpoint -----------------------------------------------


@pytest.mark.parametrize("changed, old, new", [
    ("models/robot.xml", 'timestep="0.004"', 'timestep="0.002"'),
    ("models/parts/arm.xml", 'mass="0.3"', 'mass="0.4"'),     # a file the model includes
    ("tasks/task.yaml", "episode_steps: 10", "episode_steps: 11"),
    ("tasks/reward.py", "0.1 *", "0.2 *"),
])
def test_the_digest_changes_with_the_model_its_includes_the_task_file_and_the_reward(tmp_path, changed, old, new):
    write_included_model(tmp_path)
    task_path = write_included_task(tmp_path)
    digest = make_env(str(task_path)).unwrapped.digest
    assert current_digest(task_path) == digest and len(digest) == 64
    text = (tmp_path / changed).read_text()
    assert old in text
    (tmp_path / changed).write_text(text.replace(old, new))
    assert current_digest(task_path) != digest
    (tmp_path / changed).write_text(text)
    assert current_digest(task_path) == digest  # the same contents, the same digest


def test_the_digest_is_of_the_contents_not_the_folder(tmp_path):
    write_included_model(tmp_path / "here")
    write_included_model(tmp_path / "there")
    assert current_digest(write_included_task(tmp_path / "here")) == current_digest(
        write_included_task(tmp_path / "there"))


def test_env_identity_is_the_tasks_absolute_path_and_digest(tmp_path, monkeypatch):
    write_task(tmp_path)
    monkeypatch.chdir(tmp_path)
    env = make_env("task.yaml")
    assert env_identity(env, "task.yaml") == (str((tmp_path / "task.yaml").resolve()), current_digest("task.yaml"))
    assert env_identity(make_env("Pendulum-v1"), "Pendulum-v1") == ("Pendulum-v1", "")


def test_same_env_compares_task_files_by_their_resolved_path(tmp_path, monkeypatch):
    write_task(tmp_path)
    write_task(tmp_path / "other")
    monkeypatch.chdir(tmp_path)
    absolute = str((tmp_path / "task.yaml").resolve())
    assert same_env("task.yaml", absolute) and same_env(absolute, "other/../task.yaml")
    assert not same_env("task.yaml", "other/task.yaml")
    assert same_env("Pendulum-v1", "Pendulum-v1") and not same_env("Pendulum-v1", "MountainCarContinuous-v0")


def test_task_change_warns_with_both_digests_only_when_the_task_changed(tmp_path):
    path = write_task(tmp_path)
    trained = current_digest(path)
    path.write_text(path.read_text().replace("episode_steps: 50", "episode_steps: 60"))
    env = make_env(str(path))
    now = env.unwrapped.digest
    warning = task_change(env, trained)
    assert warning.startswith(f"{path} has changed since the actor was trained")
    assert trained[:16] in warning and now[:16] in warning and trained[:16] != now[:16]
    assert task_change(env, now) == "" and task_change(env, "") == ""
    assert task_change(make_env("Pendulum-v1"), trained) == ""  # a gymnasium id has no task to change
