"""The interface file that feeds a gymnasium MuJoCo env's actor from ros2_control topics.

Which joint's position or velocity each observation entry is, is found by probing the env:
set the state to marker values (every qpos and qvel entry distinct), read `_get_obs()`, and
look each entry up among the markers. Large velocity markers show where the env clips
(Hopper-v5 and Walker2d-v5 clip velocities to +-10). An entry that is no joint position or
velocity (Pendulum's cos/sin, Ant's contact forces) means the env cannot be fed from
joint_states alone: an EnvError names it. A task file's interface is read from its layout
instead (ddpg_ros.interface.for_task), which names its sensors too.
"""

from __future__ import annotations

import numpy as np

from ddpg_ros.envs import EnvError, make_env
from ddpg_ros.joints import MujocoJoints
from ddpg_ros.interface.file import FLOAT64_ARRAY, JOINT_STATE, Interface, Sink, Source
from ddpg_ros.ros.names import COMMANDS as COMMANDS_TOPIC
from ddpg_ros.ros.names import JOINT_STATES as JOINT_STATES_TOPIC
from ddpg_ros.interface.for_task import interface_for_task
from ddpg_ros.task.task_file import is_task_path
POSITION_BASE, VELOCITY_BASE, LARGE_VELOCITY_BASE = 0.1, 0.5, 1000.0
STEP = 1e-3  # markers are BASE + STEP * index: distinct, and exact in float32 to 1e-7


def _observe(base, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    base.set_state(qpos, qvel)
    return np.asarray(base._get_obs(), dtype=np.float64)


def _entries(env_id: str, base, joints: MujocoJoints) -> list[tuple[str, str, float | None]]:
    """(field, joint, clip) of each observation entry."""
    qpos = POSITION_BASE + STEP * np.arange(base.model.nq)
    qvel = VELOCITY_BASE + STEP * np.arange(base.model.nv)
    small = _observe(base, qpos, qvel)
    large = _observe(base, qpos, LARGE_VELOCITY_BASE + STEP * np.arange(base.model.nv))
    markers = {("position", name): qpos[adr] for name, adr in zip(joints.names, joints.qpos_addresses)}
    markers.update({("velocity", name): qvel[adr] for name, adr in zip(joints.names, joints.qvel_addresses)})
    entries = []
    for i, value in enumerate(small):
        found = [key for key, marker in markers.items() if abs(marker - value) < STEP / 4]
        if len(found) != 1:
            raise EnvError(f"{env_id}: observation[{i}] is not a position or velocity of a hinge or slide joint; "
                           "write the interface file by hand")
        field, name = found[0]
        clipped = field == "velocity" and abs(large[i]) < LARGE_VELOCITY_BASE / 2
        entries.append((field, name, float(abs(large[i])) if clipped else None))
    return entries


def _group(entries: list[tuple[str, str, float | None]]) -> list[Source]:
    """Consecutive entries of one field and clip become one JointState source."""
    sources: list[Source] = []
    for field, name, clip in entries:
        clip_range = (-clip, clip) if clip else None
        last = sources[-1] if sources else None
        if last and last.field == field and last.clip == clip_range:
            sources[-1] = Source(last.topic, JOINT_STATE, joints=last.joints + (name,), field=field, clip=clip_range)
        else:
            sources.append(Source(JOINT_STATES_TOPIC, JOINT_STATE, joints=(name,), field=field, clip=clip_range))
    return sources


def interface_for_env(env_id: str) -> Interface:
    """joint_states in, forward_command_controller/commands out, acting once per joint_states."""
    env = make_env(env_id)
    try:
        if is_task_path(env_id):
            return interface_for_task(env)
        base = env.unwrapped
        joints = MujocoJoints.of_env(env)
        if joints is None or not hasattr(base, "_get_obs") or not hasattr(base, "set_state"):
            raise EnvError(f"{env_id} is not a MuJoCo env: there are no joints to read")
        actuated = joints.actuated_joint_names()
        sources = _group(_entries(env_id, base, joints))
    finally:
        env.close()
    return Interface(tuple(sources), Sink(COMMANDS_TOPIC, FLOAT64_ARRAY, joints=tuple(actuated)),
                     trigger=JOINT_STATES_TOPIC, rate_hz=0.0, max_age=0.0)
