"""`trainer robustness`: the perturbations are what they claim (checked against MuJoCo stepped
by hand), and the grid's JSON, plot and bad inputs."""

from __future__ import annotations

import json

import gymnasium as gym
import mujoco
import numpy as np
import pytest

from helpers.ros_testing import live_and_in_process_grids, make_checkpoint
from ddpg_ros.perturbation import PerturbedEnv, Perturbation

ACTIONS = np.random.default_rng(0).uniform(-1, 1, (30, 6))  # HalfCheetah-v5: dt 50 ms = 5 substeps of 10 ms


def perturbed_run(perturbation: Perturbation) -> np.ndarray:
    env = PerturbedEnv(gym.make("HalfCheetah-v5"), perturbation, np.ones(17), seed=0)
    observations = [env.reset(seed=3)[0]]
    observations += [env.step(a)[0] for a in ACTIONS]
    return np.array(observations)


def by_hand(previous_substeps: int, steps_back: int = 0) -> np.ndarray:
    """HalfCheetah stepped directly: each step's first `previous_substeps` substeps with the
    command from `steps_back + 1` steps before, the rest with the one from `steps_back` before."""
    env = gym.make("HalfCheetah-v5")
    observations = [env.reset(seed=3)[0]]
    model, data = env.unwrapped.model, env.unwrapped.data

    def command(t: int) -> np.ndarray:
        return ACTIONS[t] if t >= 0 else np.zeros(6)

    for t in range(len(ACTIONS)):
        data.ctrl[:] = command(t - steps_back - 1)
        mujoco.mj_step(model, data, nstep=previous_substeps)
        data.ctrl[:] = command(t - steps_back)
        mujoco.mj_step(model, data, nstep=5 - previous_substeps)
        observations.append(env.unwrapped._get_obs())
    return np.array(observations)


@pytest.mark.parametrize("delay_ms, previous_substeps, steps_back", [
    (0, 0, 0), (20, 2, 0), (30, 3, 0), (50, 5, 0), (70, 2, 1), (100, 5, 1),
])
def test_action_delay_holds_the_previous_command_for_the_first_d_ms(delay_ms, previous_substeps, steps_back):
    np.testing.assert_array_equal(perturbed_run(Perturbation(action_delay_ms=delay_ms)),
                                  by_hand(previous_substeps, steps_back))


def test_every_step_dropped_holds_what_was_applied_before_the_first():
    np.testing.assert_array_equal(perturbed_run(Perturbation(drop_rate=1.0)), by_hand(5, 10**6))


def test_observation_noise_is_scaled_per_dimension_and_leaves_the_physics_alone():
    scale = np.linspace(0.1, 1.7, 17)
    env = PerturbedEnv(gym.make("HalfCheetah-v5"), Perturbation(obs_noise=0.5), scale, seed=0)
    seen = [env.reset(seed=3)[0]] + [env.step(a)[0] for a in ACTIONS]
    true = by_hand(0)
    noise = (np.array(seen) - true) / scale  # the physics is the nominal run's
    assert abs(noise.std() - 0.5) < 0.05 and abs(noise.mean()) < 0.05


def test_the_grid_json_plot_and_nominal_cell(tmp_path, trainer):
    actor = make_checkpoint(tmp_path / "actor.safetensors", "Pendulum-v1")
    out_json, out_png = tmp_path / "r.json", tmp_path / "r.png"
    result = trainer("robustness", str(actor), "--obs-noise", "0", "0.3", "--action-delay-ms", "0", "100",
                     "--drop-rate", "0", "0.5", "--episodes", "3", "--json", str(out_json), "--plot", str(out_png),
                     "--no-progress")
    assert result.returncode == 0, result.stderr
    grid = json.loads(out_json.read_text())
    assert grid["env"] == "Pendulum-v1" and grid["actor"] == str(actor) and len(grid["nominal"]["obs_std"]) == 3
    assert [(c["obs_noise"], c["action_delay_ms"], c["drop_rate"]) for c in grid["cells"]] == [
        (n, d, p) for n in (0.0, 0.3) for d in (0.0, 100.0) for p in (0.0, 0.5)]
    assert all(c["episodes"] == 3 and {"return_mean", "return_std"} <= set(c) for c in grid["cells"])
    # The unperturbed cell is the nominal run: the same episode seeds.
    assert grid["cells"][0]["return_mean"] == grid["nominal"]["return_mean"]
    assert len({c["return_mean"] for c in grid["cells"]}) > 1
    assert out_png.read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize("args, message", [
    (["--env", "NoSuchEnv-v0"], "cannot make gymnasium env 'NoSuchEnv-v0'"),
    (["--obs-noise", "-0.1"], "--obs-noise must be >= 0"),
    (["--action-delay-ms", "-5"], "--action-delay-ms must be >= 0"),
    (["--drop-rate", "1.5"], "--drop-rate must be in [0, 1]"),
    (["--action-delay-ms", "10000"], "is not shorter than an episode of Pendulum-v1 (200 steps of 50 ms"),
    (["--env", "MountainCarContinuous-v0"], "is for obs 3 / act 1, MountainCarContinuous-v0 has 2 / 1"),
    (["--live", "logs", "--episodes", "101"], "--live runs at most 100 --episodes per cell, got 101"),
])
def test_bad_grids_fail_with_one_line(tmp_path, trainer, args, message):
    actor = make_checkpoint(tmp_path / "actor.safetensors", "Pendulum-v1")
    result = trainer("robustness", str(actor), *args, "--json", str(tmp_path / "r.json"), "--no-progress")
    assert result.returncode == 2 and message in result.stderr and "Traceback" not in result.stderr, result.stderr
    assert not (tmp_path / "r.json").exists()


def test_live_cells_through_sim_node_and_policy_node_are_the_in_process_ones(tmp_path, trainer):
    """--live runs each cell through the real loop; with the same episode seeds and noise seed,
    what the loop adds (float32 messages) must not change a return beyond rounding. Drops are
    drawn by sim_node's own generator, so that cell is compared only with the nominal one."""
    actor = make_checkpoint(tmp_path / "actor.safetensors", "Pendulum-v1")
    live, in_process = live_and_in_process_grids(trainer, actor, tmp_path, "--obs-noise", "0", "0.3",
                                                 "--action-delay-ms", "0", "100", "--episodes", "2")
    assert live["mode"] == "live" and in_process["mode"] == "in-process"
    assert live["deadline_misses"] == 0 and "deadline_misses" not in in_process  # a 5 s timeout, an idle policy
    assert live["nominal_in_process"]["return_mean"] == in_process["nominal"]["return_mean"]
    assert live["nominal"]["return_mean"] == pytest.approx(in_process["nominal"]["return_mean"], rel=1e-3)
    for got, expected in zip(live["cells"], in_process["cells"]):
        assert got["return_mean"] == pytest.approx(expected["return_mean"], rel=1e-3), (got, expected)
    assert len({c["return_mean"] for c in live["cells"]}) == 4  # each perturbation did something
    assert sorted(p.name for p in (tmp_path / "logs").iterdir()) == [f"cell_{n}" for n in range(1, 6)]

    dropped = trainer("robustness", str(actor), "--drop-rate", "0.5", "--episodes", "2", "--live",
                      str(tmp_path / "logs2"), "--json", str(tmp_path / "d.json"), "--plot", str(tmp_path / "d.png"),
                      "--no-progress")
    assert dropped.returncode == 0, dropped.stderr
    cell = json.loads((tmp_path / "d.json").read_text())["cells"][0]
    assert cell["return_mean"] != live["nominal"]["return_mean"]
    sim = json.loads((tmp_path / "logs2" / "cell_2" / "sim.json").read_text())
    assert sim["dropped"] > 0.3 * sim["steps"] and sim["episodes"] == 2, sim
