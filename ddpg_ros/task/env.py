"""The task file's robot as a gymnasium env: gymnasium's MujocoEnv (so rendering, `set_state`,
`dt` and ddpg_ros.perturbation's substep delay work as for its own robots) with the task's
observation, action, reward, episode length and reset.

One step applies the action to the task's actuators (the others get 0) for `frame_skip`
model timesteps, then evaluates the model at the new state (mj_forward), so that the sensors
in the observation read the state the joints are in, as a robot's sensors would. The reward
is the task's function on (obs, action, next_obs), checked on every call.
"""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.envs.mujoco import MujocoEnv
from gymnasium.envs.registration import EnvSpec

from ddpg_ros.randomization import RandomizeError, resolve as resolve_randomize
from ddpg_ros.reward_function import RewardError, checked_reward, load_reward
from ddpg_ros.task.layout import TaskLayout, compile_model, resolve
from ddpg_ros.task.task_file import TaskError, TaskFile, read_task_file

log = logging.getLogger("ddpg_ros.task")
PROBE = "the model's initial state"  # where the reward is first called, before any episode


class TaskEnv(MujocoEnv):
    def __init__(self, task: TaskFile, render_mode: str | None = None):
        self.task = task
        self._model = compile_model(task)
        self.layout: TaskLayout = resolve(task, self._model)
        _check_randomize(task, self._model)
        self.metadata = {"render_modes": ["human", "rgb_array", "depth_array"],
                         "render_fps": int(round(1.0 / task.control_period))}
        space = gym.spaces.Box(-np.inf, np.inf, (self.layout.obs_dim,), dtype=np.float64)
        super().__init__(str(task.model), self.layout.frame_skip, space, render_mode=render_mode)
        self.reward = _checked_task_reward(task, self.layout, self.data, self._model)
        self.digest = task_digest(task, self.model)
        self._last_obs = self._get_obs()
        self._step_index = 0

    def _initialize_simulation(self):
        return self._model, mujoco.MjData(self._model)  # compiled once, with the task's error messages

    def _set_action_space(self):
        self.action_space = gym.spaces.Box(self.layout.low.astype(np.float32), self.layout.high.astype(np.float32),
                                           dtype=np.float32)
        return self.action_space

    def _get_obs(self) -> np.ndarray:
        return self.layout.observe(self.data)

    def ctrl_of(self, action: np.ndarray) -> np.ndarray:
        """The model's whole ctrl vector for the task's `action`: 0 on actuators the task leaves out."""
        ctrl = np.zeros(self.model.nu)
        ctrl[self.layout.actuator_ids] = action
        return ctrl

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        return super().reset(seed=None if seed is None else seed + self.task.seed_offset, options=options)

    def reset_model(self) -> np.ndarray:
        noise = self.task.reset_noise
        qpos = self.init_qpos + self.np_random.uniform(-noise, noise, self.model.nq)
        qvel = self.init_qvel + self.np_random.uniform(-noise, noise, self.model.nv)
        for address, low, high in self.layout.reset_joints:
            qpos[address] = self.np_random.uniform(low, high)
        self.set_state(qpos, qvel)  # ends with mj_forward: the sensors read the reset state
        self._last_obs, self._step_index = self._get_obs(), 0
        return self._last_obs.copy()  # the caller's array: _last_obs is what the next reward gets as obs

    def step(self, action):
        action = np.clip(np.asarray(action, dtype=np.float64), self.layout.low, self.layout.high)
        unstable_before = self._unstable_count()
        self.do_simulation(self.ctrl_of(action), self.frame_skip)
        mujoco.mj_forward(self.model, self.data)
        next_obs = self._get_obs()
        diverged = self._diverged(next_obs, unstable_before)
        if diverged:
            log.warning("%s: %s at t=%.3f s (step %d); the episode ends there", self.task.path.name, diverged,
                        self.data.time, self._step_index)
            return self._last_obs.copy(), 0.0, False, True, {"diverged": diverged}
        reward, terminated = self.reward(self._step_index, self._last_obs, action, next_obs)
        self._last_obs, self._step_index = next_obs, self._step_index + 1
        return next_obs.copy(), reward, terminated, False, {}

    def _unstable_count(self) -> int:
        return int(self.data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number)

    def _diverged(self, next_obs: np.ndarray, unstable_before: int) -> str:
        """Why the physics is no longer usable ("" while it is): MuJoCo reset an unstable state
        (Nan, Inf or a huge acceleration), or the observation is not finite."""
        if self._unstable_count() > unstable_before:
            return "the physics diverged (MuJoCo: Nan, Inf or huge value in QACC; it reset the state)"
        if not np.all(np.isfinite(next_obs)):
            return "the observation is not finite"
        return ""


def _check_randomize(task: TaskFile, model: mujoco.MjModel) -> None:
    """The randomize section's names in the model (the env applies it only where a program wraps it:
    ddpg_ros.randomization), checked wherever the task is made, as the observation's are."""
    if task.randomize is not None:
        try:
            resolve_randomize(model, task.randomize)
        except RandomizeError as exc:
            raise TaskError(f"task {task.path}: {exc}") from None


def _checked_task_reward(task: TaskFile, layout: TaskLayout, data, model):
    """The task's reward, loaded and called once at the model's initial state, so that a reward
    that fails to import, raises or returns no number is an error before anything runs."""
    try:
        function = load_reward(task.reward, where="reward")
    except RewardError as exc:
        raise TaskError(f"task {task.path}: {exc}") from exc
    # Named with its file: a reward that fails later, in episode 300, says which task it belongs to.
    reward = checked_reward(function, f"task {task.path}: reward {task.reward}")
    mujoco.mj_forward(model, data)
    obs = layout.observe(data)
    reward(PROBE, obs, np.clip(np.zeros(len(layout.low)), layout.low, layout.high), obs)
    return reward


def task_digest(task: TaskFile, model: mujoco.MjModel) -> str:
    """sha256 of the task file, the compiled model (every included file and mesh in it) and a reward file."""
    digest = hashlib.sha256(task.path.read_bytes())
    compiled = np.zeros(mujoco.mj_sizeModel(model), dtype=np.uint8)
    mujoco.mj_saveModel(model, None, compiled)
    digest.update(compiled.tobytes())
    reward_file = Path(task.reward.rpartition(":")[0])
    if reward_file.suffix == ".py" and reward_file.is_file():
        digest.update(reward_file.read_bytes())
    return digest.hexdigest()


def current_digest(path: str | Path) -> str:
    """The digest of the task at `path` as it is now (TaskError if it no longer loads)."""
    task = read_task_file(path)
    return task_digest(task, compile_model(task))


def make_task_env(path: str | Path, max_episode_steps: int | None = None) -> gym.Env:
    """The task file's env as gym.make makes a registered one (time limit, order and API checks)."""
    task = read_task_file(path)
    spec = EnvSpec(id=task.path.name, entry_point=TaskEnv, kwargs={"task": task},
                   max_episode_steps=task.episode_steps)
    return gym.make(spec, max_episode_steps=max_episode_steps) if max_episode_steps else gym.make(spec)
