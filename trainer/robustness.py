"""`trainer robustness ACTOR`: how a trained actor's noise-free return degrades under sensor
noise, action delay and dropped steps, over a grid of every combination.

- Observation noise: Gaussian, `obs_noise` times each dimension's standard deviation over
  the nominal episodes (or in raw units), on what the actor sees; the physics is untouched.
- Action delay: the previous action holds for the first `delay_ms` of each step. In MuJoCo
  envs that happens inside the frame-skip substeps (HalfCheetah: 5 substeps of 10 ms), so a
  delay below the control period splits a step; beyond it, whole steps plus the remainder.
  Envs without substeps (Pendulum) round the delay to whole steps.
- Drops: with probability `drop_rate` a step applies the last applied action instead (hold),
  as sim_node's fallback does on a deadline miss.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict, dataclass
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np

from trainer.evaluation import episode_returns


@dataclass(frozen=True)
class Perturbation:
    obs_noise: float = 0.0       # Gaussian std: multiples of each dimension's nominal std, or raw units
    action_delay_ms: float = 0.0
    drop_rate: float = 0.0

    def to_dict(self) -> dict:
        return asdict(self)


class PerturbedEnv(gym.Wrapper):
    """The env as a perturbed real-time loop would present it to the actor."""

    def __init__(self, env: gym.Env, perturbation: Perturbation, obs_scale: np.ndarray, seed: int):
        super().__init__(env)
        self.p, self.obs_scale = perturbation, np.asarray(obs_scale, dtype=np.float64)
        self.rng = np.random.default_rng(seed)
        self.dt = float(getattr(env.unwrapped, "dt", 1.0))  # no dt (MountainCar): no delay, checked before
        unwrapped = env.unwrapped
        self.substep = float(unwrapped.model.opt.timestep) if hasattr(unwrapped, "_step_mujoco_simulation") else None
        steps_back = math.ceil(perturbation.action_delay_ms / 1e3 / self.dt)
        self.commands: deque[np.ndarray] = deque(maxlen=steps_back + 2)  # newest last
        if self.substep is not None and perturbation.action_delay_ms > 0:
            # gymnasium's MujocoEnv steps all frame-skip substeps with one ctrl here; ours
            # splits them. (A delay off the substep grid takes effect at the next substep.)
            unwrapped._step_mujoco_simulation = self._delayed_substeps

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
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
        if self.p.obs_noise <= 0:
            return obs
        return (obs + self.rng.standard_normal(obs.shape) * self.p.obs_noise * self.obs_scale).astype(obs.dtype)

    def _command_at(self, lag: float) -> np.ndarray:
        """The command in effect `lag` seconds before this step's start: the one of the step
        that began ceil(lag / dt) steps earlier (zero before the episode's first)."""
        back = math.ceil(lag / self.dt - 1e-9)
        return self.commands[-1 - back] if back < len(self.commands) else self.commands[0]

    def _whole_step_delayed(self) -> np.ndarray:
        steps = round(self.p.action_delay_ms / 1e3 / self.dt)
        return self._command_at(steps * self.dt) if steps else self.commands[-1]

    def _delayed_substeps(self, ctrl, n_frames: int) -> None:
        """MujocoEnv._step_mujoco_simulation with the delay: each substep applies the command in
        effect at (its time - delay)."""
        unwrapped, delay = self.env.unwrapped, self.p.action_delay_ms / 1e3
        for i in range(n_frames):
            lag = delay - i * self.substep  # how far before this step's start the command came
            unwrapped.data.ctrl[:] = self._command_at(lag) if lag > 1e-12 else ctrl
            mujoco.mj_step(unwrapped.model, unwrapped.data)
        mujoco.mj_rnePostConstraint(unwrapped.model, unwrapped.data)


def check_grid(env: gym.Env, noises: list[float], delays_ms: list[float], drops: list[float]) -> None:
    """ValueError for a grid the env cannot take: negative noise or delay, a drop rate outside
    [0, 1], a delay as long as the whole episode."""
    if any(not s >= 0 for s in noises):
        raise ValueError(f"--obs-noise must be >= 0, got {noises}")
    if any(not d >= 0 for d in delays_ms):
        raise ValueError(f"--action-delay-ms must be >= 0, got {delays_ms}")
    if any(not 0 <= p <= 1 for p in drops):
        raise ValueError(f"--drop-rate must be in [0, 1], got {drops}")
    longest = max(delays_ms, default=0)
    dt = getattr(env.unwrapped, "dt", None)
    if longest > 0 and dt is None:
        raise ValueError(f"{env.spec.id} has no control period (no dt), so --action-delay-ms has no meaning there")
    limit = env.spec.max_episode_steps if env.spec else None
    if longest > 0 and limit and longest >= limit * dt * 1e3:
        raise ValueError(f"--action-delay-ms {longest:g} is not shorter than an episode of {env.spec.id} "
                         f"({limit} steps of {dt * 1e3:g} ms = {limit * dt * 1e3:g} ms)")


def nominal(env: gym.Env, policy, episodes: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(returns, each observation dimension's std) of unperturbed episodes."""
    seen: list[np.ndarray] = []

    def act(obs):
        seen.append(obs)
        return policy(obs)

    returns = episode_returns(env, act, range(seed, seed + episodes))
    return returns, np.std(np.array(seen), axis=0)


def cell_returns(env: gym.Env, policy, perturbation: Perturbation, obs_scale: np.ndarray,
                 episodes: int, seed: int) -> np.ndarray:
    """The returns of the same episode seeds as the nominal ones, perturbed (noise and drops
    drawn from `seed`: every cell sees the same random numbers)."""
    perturbed = PerturbedEnv(env, perturbation, obs_scale, seed)
    return episode_returns(perturbed, policy, range(seed, seed + episodes))


def run_grid(policy, actor_path, env_id: str, cells: list[Perturbation], episodes: int, seed: int,
             absolute: bool, progress: bool = True) -> dict:
    """The JSON of `trainer robustness` for `policy` (a ddpg_ros.policy.Policy, loaded from
    `actor_path`): the nominal returns and one entry per cell."""
    from tqdm import tqdm

    from ddpg_ros.envs import make_env

    env = make_env(env_id)
    returns, obs_std = nominal(env, policy, episodes, seed)
    env.close()
    scale = np.ones_like(obs_std) if absolute else np.maximum(obs_std, 1e-8)
    out = {"env": env_id, "actor": str(actor_path), "episodes": episodes, "seed": seed,
           "obs_noise_unit": "raw" if absolute else "nominal std",
           "nominal": {"return_mean": float(returns.mean()), "return_std": float(returns.std()),
                       "obs_std": obs_std.tolist()}, "cells": []}
    for cell in tqdm(cells, disable=not progress, unit="cell", desc="robustness"):
        env = make_env(env_id)  # a fresh env per cell: the delay patches its MuJoCo stepping
        got = cell_returns(env, policy, cell, scale, episodes, seed)
        env.close()
        out["cells"].append({**cell.to_dict(), "return_mean": float(got.mean()), "return_std": float(got.std()),
                             "episodes": episodes})
    return out


def plot_grid(result: dict, png) -> None:
    """Return against delay and noise: a heatmap at the first drop rate, and one curve per noise
    level (per drop rate, dashed, where there are several)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = result["cells"]
    noises = sorted({c["obs_noise"] for c in cells})
    delays = sorted({c["action_delay_ms"] for c in cells})
    drops = sorted({c["drop_rate"] for c in cells})
    ret = {(c["obs_noise"], c["action_delay_ms"], c["drop_rate"]): c["return_mean"] for c in cells}
    fig, (heat, curves) = plt.subplots(1, 2, figsize=(12, 4.5), dpi=110)
    grid = np.array([[ret[(n, d, drops[0])] for d in delays] for n in noises])
    image = heat.imshow(grid, origin="lower", aspect="auto", cmap="viridis")
    heat.set_xticks(range(len(delays)), [f"{d:g}" for d in delays])
    heat.set_yticks(range(len(noises)), [f"{n:g}" for n in noises])
    heat.set_xlabel("action delay (ms)")
    heat.set_ylabel(f"observation noise ({result['obs_noise_unit']})")
    heat.set_title(f"return, drop rate {drops[0]:g}")
    fig.colorbar(image, ax=heat)
    for drop, style in zip(drops, ("-", "--", ":", "-.")):
        for n in noises:
            curves.plot(delays, [ret[(n, d, drop)] for d in delays], style, marker="o",
                        label=f"noise {n:g}" + (f", drop {drop:g}" if len(drops) > 1 else ""))
    curves.axhline(result["nominal"]["return_mean"], color="grey", linewidth=0.8, label="nominal")
    curves.set_xlabel("action delay (ms)")
    curves.set_ylabel("noise-free return (mean)")
    curves.set_title(f"{result['env']}: {Path(result['actor']).name}")
    curves.grid(alpha=0.3)
    curves.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(png)
    plt.close(fig)
