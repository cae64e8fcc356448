"""a task file's model, observation and action layout, and its reward over 100 random actions: what to run first on your own robot

`trainer check-task TASK.yaml` loads the task as `trainer gym --env TASK.yaml` does (every name
checked against the compiled model, the reward imported and probed), prints what the actor will
see and drive and what its `randomize:` section varies, then steps seeded uniform random actions through the env, resetting when an
episode ends, and prints the reward's range. `trainer interface --env TASK.yaml --print` prints
the same. Nothing is written.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

from ddpg_ros.envs import EnvError, make_env
from ddpg_ros.joints import MujocoJoints
from ddpg_ros.task.task_file import TaskFile, is_task_path

RANDOM_STEPS = 100  # enough to meet a reward that fails away from the initial state, under a second on the example


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("task", help="a task file (docs/tasks.md)")
    parser.add_argument("--seed", type=int, default=0, help="seeds the random actions and the resets")


def main(args: argparse.Namespace) -> int:
    print(task_report(args.task, args.seed))
    return 0


def task_report(path: str, seed: int) -> str:
    """The report's lines: the model, the observation and action layout, the episode, the reward's range."""
    if not is_task_path(path):
        raise EnvError(f"{path} is not a task file: give a path ending in .yaml (docs/tasks.md)")
    env = make_env(path, seed=seed)
    try:
        task = env.unwrapped.task
        lines = [f"task {task.path}", *_model_lines(env), *_observation_lines(env), *_action_lines(env),
                 _episode_line(task), *_randomize_lines(env), _camera_line(env), _reward_line(env, seed)]
    finally:
        env.close()
    return "\n".join(lines)


def _model_lines(env: gym.Env) -> list[str]:
    base = env.unwrapped
    timestep = base.model.opt.timestep
    return [f"model {base.task.model}",
            f"  timestep {timestep:g} s x frame skip {base.frame_skip} = control period {base.dt:g} s "
            f"({1 / base.dt:g} Hz)"]


def _observation_lines(env: gym.Env) -> list[str]:
    parts = env.unwrapped.layout.observation
    width = max(len(part.label) for part in parts)
    lines, offset = [f"observation: {_values(sum(part.size for part in parts))}, in this order"], 0
    for part in parts:
        lines.append(f"  [{offset}:{offset + part.size}]  size {part.size}  {part.label:<{width}}  "
                     f"{', '.join(part.names)}")
        offset += part.size
    return lines


def _action_lines(env: gym.Env) -> list[str]:
    layout = env.unwrapped.layout
    driven = MujocoJoints.of_env(env).actuated_joint_names()
    lines = [f"action: {_values(len(layout.actuator_names))}, bounds from ctrlrange"]
    for i, (name, actuator) in enumerate(zip(layout.actuator_names, layout.actuator_ids)):
        lines.append(f"  [{i}]  {name}  drives {driven[actuator]}  in [{layout.low[i]:g}, {layout.high[i]:g}]")
    return lines


def _values(count: int) -> str:
    return f"{count} value" if count == 1 else f"{count} values"


def _episode_line(task: TaskFile) -> str:
    ranges = "".join(f"; {name} position uniform in [{low:g}, {high:g}]" for name, low, high in task.reset_joints)
    return (f"episode: {task.episode_steps} steps ({task.episode_steps * task.control_period:g} s); "
            f"reset: qpos0 and qvel0 + uniform noise of half-width {task.reset_noise:g}{ranges}")


def _randomize_lines(env: gym.Env) -> list[str]:
    """The randomize section as trainer gym and sim_node's `randomize` draw it (the reward range below is nominal)."""
    base = env.unwrapped
    if base.task.randomize is None:
        return ["randomize: none (the nominal model in every episode)"]
    return ["randomize: drawn at each reset from the episode's seed (trainer gym's exploring env; sim_node with "
            "randomize naming this file)", *base.task.randomize.describe(base.model)]


def _camera_line(env: gym.Env) -> str:
    """What `--video` records through: the task's camera, else the default tracking view (trainer.video)."""
    import mujoco  # lazy: trainer imports every command's module as it starts, and mujoco takes 0.3 s

    base = env.unwrapped
    if base.task.camera is not None:
        return f"camera: {base.task.camera} (camera #{base.layout.camera} of the model): --video records through it"
    if base.model.nbody < 2:
        return "camera: none named; --video records through the model's free camera"
    root = mujoco.mj_id2name(base.model, mujoco.mjtObj.mjOBJ_BODY, 1) or "#1"
    return f"camera: none named; --video tracks the root body {root} from the side"


def _reward_line(env: gym.Env, seed: int) -> str:
    """Steps RANDOM_STEPS uniform actions, resetting at each episode's end, and sums up their rewards."""
    rewards, terminated_count, truncated_count = [], 0, 0
    env.reset(seed=seed)
    for _ in range(RANDOM_STEPS):
        _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        rewards.append(reward)
        terminated_count, truncated_count = terminated_count + terminated, truncated_count + truncated
        if terminated or truncated:
            env.reset()
    return (f"reward {env.unwrapped.task.reward} over {RANDOM_STEPS} random actions (seed {seed}): "
            f"min {np.min(rewards):.4g} mean {np.mean(rewards):.4g} max {np.max(rewards):.4g}; "
            f"episodes ended: {terminated_count} terminated, {truncated_count} truncated")
