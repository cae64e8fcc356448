"""ddpg_ros.envs: the scaling between the agent's [-1, 1] actions and an env's bounds, an env's
time step, and telling a task's env from a gymnasium one."""

import numpy as np


def test_action_scaler_maps_the_agents_range_onto_the_bounds_and_back():
    from ddpg_ros.ddpg.action_scaler import ActionScaler

    scaler = ActionScaler([-2.0, 0.0], [2.0, 10.0])  # Pendulum's +-2 and an asymmetric [0, 10]
    np.testing.assert_allclose(scaler.to_env(np.array([-1.0, -1.0])), [-2.0, 0.0])
    np.testing.assert_allclose(scaler.to_env(np.array([1.0, 0.0])), [2.0, 5.0])
    np.testing.assert_allclose(scaler.to_env(np.array([3.0, -7.0])), [2.0, 0.0])  # clamped into the bounds
    env_units = np.array([[-1.5, 2.5], [0.5, 9.0]])
    np.testing.assert_allclose(scaler.to_normalised(env_units), [[-0.75, -0.5], [0.25, 0.8]])
    np.testing.assert_allclose(scaler.to_env(scaler.to_normalised(env_units[0])), env_units[0])


def test_task_env_of_finds_a_task_under_its_wrappers_and_nothing_in_a_gymnasium_env():
    import gymnasium as gym

    from ddpg_ros.envs import make_env, task_env_of
    from ddpg_ros.perturbation import PerturbedEnv, TrainingPerturbation
    from ddpg_ros.task.env import TaskEnv

    task = make_env("examples/cart_pole/task.yaml")  # a TimeLimit'd TaskEnv
    wrapped = PerturbedEnv(gym.wrappers.ClipAction(task), TrainingPerturbation(obs_noise=0.1), obs_scale=None, seed=0)
    found = task_env_of(wrapped)
    assert isinstance(found, TaskEnv) and found is task.unwrapped
    # HalfCheetah is a MujocoEnv too (model, data, dt) but no task file's env.
    for env_id in ("Pendulum-v1", "HalfCheetah-v5"):
        assert task_env_of(gym.wrappers.ClipAction(make_env(env_id))) is None


def test_env_dt_is_the_control_period_or_none_where_an_env_has_none():
    import pytest

    from ddpg_ros.envs import env_dt, make_env
    from ddpg_ros.perturbation import Perturbation, PerturbedEnv

    assert env_dt(make_env("Pendulum-v1")) == pytest.approx(0.05)
    assert env_dt(make_env("HalfCheetah-v5")) == pytest.approx(0.01 * 5)  # timestep x frame skip
    no_dt = make_env("MountainCarContinuous-v0")
    assert env_dt(no_dt) is None
    # Unperturbed in time it steps as ever; a delay has no step to count in and is refused.
    env = PerturbedEnv(no_dt, Perturbation(obs_noise=0.1), np.ones(2), seed=0)
    env.reset(seed=0)
    env.step(np.array([0.5]))
    with pytest.raises(ValueError, match="env.dt"):
        env.set(Perturbation(action_delay_ms=5.0))
