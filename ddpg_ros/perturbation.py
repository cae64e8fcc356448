"""The env as a perturbed real-time loop presents it to the actor: sensor noise, action delay
and dropped steps. `trainer robustness` measures an actor under a fixed `Perturbation`;
`trainer gym --obs-noise/--action-delay-ms/--drop-rate` trains under a `TrainingPerturbation`,
which draws each episode's delay anew; sim_node (obs_noise, inject_delay_ms) perturbs its env
with `PerturbedEnv.set` while it runs. No torch, no rclpy.

- Observation noise: Gaussian, `obs_noise` times each dimension's standard deviation (over the
  nominal episodes, or over the observations seen so far in training), or in raw units, on
  what the actor sees; the physics is untouched.
- Action delay: the previous action holds for the first `delay_ms` of each step. In MuJoCo
  envs that happens inside the frame-skip substeps (HalfCheetah: 5 substeps of 10 ms), so a
  delay below the control period splits a step; beyond it, whole steps plus the remainder.
  Envs without substeps (Pendulum) round the delay to whole steps.
- Drops: with probability `drop_rate` a step applies the last applied action instead (hold),
  as sim_node's fallback does on a deadline miss.

A randomised env underneath (ddpg_ros.randomization's RandomizedEnv, a task's `randomize:`)
draws a delay per episode and hands it up in the reset's info: it adds to the delay here.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict, dataclass, replace

import gymnasium as gym
import mujoco
import numpy as np

from ddpg_ros.envs import env_dt
from ddpg_ros.randomization import EPISODE_DELAY_KEY


@dataclass(frozen=True)
class Perturbation:
    """One fixed perturbation, the same in every episode (a cell of the robustness grid)."""

    obs_noise: float = 0.0       # Gaussian std: multiples of each dimension's std, or raw units
    action_delay_ms: float = 0.0
    drop_rate: float = 0.0

    @property
    def longest_delay_ms(self) -> float:
        return self.action_delay_ms

    def draw(self, rng: np.random.Generator) -> "Perturbation":
        return self

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class TrainingPerturbation:
    """What an actor trains under: the noise and drop rate of every episode, and a delay drawn
    per episode, uniform in [0, max_action_delay_ms] (domain randomisation: one fixed delay
    would teach the actor that delay, not a tolerance of delays up to it)."""

    obs_noise: float = 0.0
    max_action_delay_ms: float = 0.0
    drop_rate: float = 0.0

    @property
    def longest_delay_ms(self) -> float:
        return self.max_action_delay_ms

    @property
    def active(self) -> bool:
        return self.obs_noise > 0 or self.max_action_delay_ms > 0 or self.drop_rate > 0

    def draw(self, rng: np.random.Generator) -> Perturbation:
        return Perturbation(self.obs_noise, float(rng.uniform(0, self.max_action_delay_ms)), self.drop_rate)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "TrainingPerturbation":
        return cls(**{k: float(v) for k, v in data.items()})


class RunningStd:
    """Each dimension's standard deviation over the observations seen so far (Welford)."""

    def __init__(self, dim: int):
        self.count, self.mean, self.m2 = 0, np.zeros(dim), np.zeros(dim)

    def add(self, x: np.ndarray) -> None:
        self.count += 1
        delta = x - self.mean
        self.mean += delta / self.count
        self.m2 += delta * (x - self.mean)

    def std(self) -> np.ndarray:
        return np.sqrt(self.m2 / max(self.count, 1))


class PerturbedEnv(gym.Wrapper):
    """The env as a perturbed real-time loop would present it to the actor. `perturbations` is a
    Perturbation or a TrainingPerturbation (drawn at each reset); `obs_scale` the noise's unit per
    dimension, or None for the running std of the clean observations seen so far."""

    def __init__(self, env: gym.Env, perturbations: Perturbation | TrainingPerturbation,
                 obs_scale: np.ndarray | None, seed: int):
        super().__init__(env)
        self.perturbations, self.rng = perturbations, np.random.default_rng(seed)
        self.p, self.added_delay_ms = perturbations.draw(self.rng), 0.0
        self.obs_scale = None if obs_scale is None else np.asarray(obs_scale, dtype=np.float64)
        self.running_std = RunningStd(env.observation_space.shape[0]) if obs_scale is None else None
        self.dt = env_dt(env)  # None (MountainCarContinuous): no delay; callers refuse one first, in their terms
        unwrapped = env.unwrapped
        self.substep = float(unwrapped.model.opt.timestep) if hasattr(unwrapped, "_step_mujoco_simulation") else None
        self.commands: deque[np.ndarray] = deque(maxlen=2)  # newest last
        self._make_room(perturbations.longest_delay_ms)

    def set(self, perturbation: Perturbation) -> None:
        """From the next step on, `perturbation` (sim_node's live parameters); the commands
        already given stay, so a longer delay reaches back into them."""
        self.perturbations, self.p = perturbation, self._with_added_delay(perturbation)
        self._make_room(self.p.longest_delay_ms)

    def _with_added_delay(self, perturbation: Perturbation) -> Perturbation:
        if not self.added_delay_ms:
            return perturbation
        return replace(perturbation, action_delay_ms=perturbation.action_delay_ms + self.added_delay_ms)

    def _make_room(self, delay_ms: float) -> None:
        """Keep enough past commands for `delay_ms`, and split MuJoCo's substeps once there is one."""
        if delay_ms > 0 and self.dt is None:
            raise ValueError("an action delay needs an env with a time step (env.dt)")
        steps_back = math.ceil(delay_ms / 1e3 / self.dt) if delay_ms > 0 else 0
        if steps_back + 2 > self.commands.maxlen:
            self.commands = deque(self.commands, maxlen=steps_back + 2)
        if self.substep is not None and delay_ms > 0:
            # gymnasium's MujocoEnv steps all frame-skip substeps with one ctrl here; ours
            # splits them. (A delay off the substep grid takes effect at the next substep.)
            self.env.unwrapped._step_mujoco_simulation = self._delayed_substeps

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        # A randomised episode's own delay (ddpg_ros.randomization, under this wrapper) adds to this one's.
        self.added_delay_ms = float(info.get(EPISODE_DELAY_KEY, 0.0))
        self.p = self._with_added_delay(self.perturbations.draw(self.rng))
        self._make_room(self.p.action_delay_ms)
        zero = np.zeros(self.env.action_space.shape, dtype=np.float64)
        self.commands.clear()
        self.commands.append(zero)  # before the first command: nothing applied
        return self._observe(obs), info

    def step(self, action):
        command = np.asarray(action, dtype=np.float64)
        if self.p.drop_rate > 0 and self.rng.random() < self.p.drop_rate:
            command = self.commands[-1]  # the fallback: hold the last applied command
        self.commands.append(command)
        applied = command if self.substep is not None else self._whole_step_delayed()
        obs, reward, terminated, truncated, info = self.env.step(applied)
        return self._observe(obs), reward, terminated, truncated, info

    def _observe(self, obs: np.ndarray) -> np.ndarray:
        if self.running_std is not None:
            self.running_std.add(obs)
        if self.p.obs_noise <= 0:
            return obs
        scale = self.obs_scale if self.obs_scale is not None else self.running_std.std()
        return (obs + self.rng.standard_normal(obs.shape) * self.p.obs_noise * scale).astype(obs.dtype)

    def _command_at(self, lag: float) -> np.ndarray:
        """The command in effect `lag` seconds before this step's start: the one of the step
        that began ceil(lag / dt) steps earlier (zero before the episode's first)."""
        back = math.ceil(lag / self.dt - 1e-9)
        return self.commands[-1 - back] if back < len(self.commands) else self.commands[0]

    def _whole_step_delayed(self) -> np.ndarray:
        steps = round(self.p.action_delay_ms / 1e3 / self.dt) if self.p.action_delay_ms > 0 else 0
        return self._command_at(steps * self.dt) if steps else self.commands[-1]

    def _delayed_substeps(self, ctrl, n_frames: int) -> None:
        """MujocoEnv._step_mujoco_simulation with the delay: each substep applies the command in
        effect at (its time - delay)."""
        unwrapped, delay = self.env.unwrapped, self.p.action_delay_ms / 1e3
        ctrl_of = getattr(unwrapped, "ctrl_of", None)  # a task's action drives some of the actuators
        for i in range(n_frames):
            lag = delay - i * self.substep  # how far before this step's start the command came
            command = self._command_at(lag)
            unwrapped.data.ctrl[:] = ctrl if lag <= 1e-12 else ctrl_of(command) if ctrl_of else command
            mujoco.mj_step(unwrapped.model, unwrapped.data)
        mujoco.mj_rnePostConstraint(unwrapped.model, unwrapped.data)
