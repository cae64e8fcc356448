"""`trainer gym --obs-noise --action-delay-ms --drop-rate`: the actor learns from what a
perturbed loop shows it, each episode with a delay of its own, and a resumed run keeps
training under the same perturbation."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

from ddpg_ros.ddpg.checkpoint import load_training
from ddpg_ros.ddpg.config import make_config
from trainer.gym_loop import GymRun
from ddpg_ros.perturbation import PerturbedEnv, TrainingPerturbation
from trainer.outputs import RunOutputs
from trainer.run_options import GymRunOptions
from trainer.run_record import RunRecord


def test_each_episode_draws_its_delay_from_zero_to_the_maximum():
    env = PerturbedEnv(gym.make("HalfCheetah-v5"), TrainingPerturbation(max_action_delay_ms=80), None, seed=0)
    delays = []
    for episode in range(200):
        env.reset(seed=episode)
        delays.append(env.p.action_delay_ms)
    assert 0 <= min(delays) < 8 and 72 < max(delays) <= 80
    assert len(set(delays)) == 200
    assert env.commands.maxlen == 2 + 2  # room for the longest delay: 80 ms is two steps of 50 ms back


def replay_of(tmp_path, name: str, perturbation: TrainingPerturbation, steps: int = 300) -> np.ndarray:
    """The observations a Pendulum GymRun stores over `steps` random-action steps."""
    config = make_config("modern", learning_starts=10**6)  # seeded uniform actions only: no actor in the way
    out = tmp_path / name
    outputs = RunOutputs(out, RunRecord(out, "gym", "Pendulum-v1", 0, config, None), "curve", resume=False)
    run = GymRun("Pendulum-v1", config, GymRunOptions(steps=steps, perturbation=perturbation), outputs)
    obs, _ = run.env.reset(seed=0)
    for step in range(steps):
        obs = run.step(step, obs)
    run.close()
    return run.replay.obs[:steps].numpy().astype(np.float64)


def test_the_replay_holds_what_the_noisy_loop_showed_in_units_of_the_running_std(tmp_path):
    clean = replay_of(tmp_path, "clean", TrainingPerturbation())
    noisy = replay_of(tmp_path, "noisy", TrainingPerturbation(obs_noise=0.5))
    # The same seeded actions on the same physics: what differs is the noise alone, in units of
    # the std of the observations so far (the first few, with a std near zero, left out).
    running_std = np.array([clean[: i + 1].std(axis=0) for i in range(len(clean))])
    noise = ((noisy - clean) / np.maximum(running_std, 1e-9))[50:]
    assert abs(noise.std() - 0.5) < 0.05 and abs(noise.mean()) < 0.05
    # Unperturbed training is the plain env, untouched.
    assert np.array_equal(clean, replay_of(tmp_path, "clean2", TrainingPerturbation()))


def test_options_are_recorded_and_a_resumed_run_keeps_them(tmp_path, trainer):
    out = tmp_path / "run"
    common = ["gym", "--env", "Pendulum-v1", "--eval-every", "200", "--eval-episodes", "1", "--learning-starts", "100",
              "--out", str(out), "--no-progress"]
    asked = ["--obs-noise", "0.2", "--action-delay-ms", "100", "--drop-rate", "0.1"]
    result = trainer(*common, "--steps", "200", *asked)
    assert result.returncode == 0, result.stderr
    expected = {"obs_noise": 0.2, "max_action_delay_ms": 100.0, "drop_rate": 0.1}
    assert json.loads((out / "summary.json").read_text())["training_perturbation"] == expected
    _, _, progress = load_training(out / "checkpoint.safetensors")
    assert progress["perturbation"] == expected

    resumed = trainer(*common, "--steps", "400", "--resume", str(out / "checkpoint.safetensors"))
    assert resumed.returncode == 0, resumed.stderr
    assert json.loads((out / "summary.json").read_text())["training_perturbation"] == expected

    changed = trainer(*common, "--steps", "600", "--resume", str(out / "checkpoint.safetensors"), "--obs-noise", "0.5")
    assert changed.returncode == 2 and "--resume goes on with it" in changed.stderr, changed.stderr


@pytest.mark.parametrize("args, message", [
    (["--obs-noise", "-0.1"], "--obs-noise must be >= 0"),
    (["--action-delay-ms", "-5"], "--action-delay-ms must be >= 0"),
    (["--drop-rate", "1"], "--drop-rate 1 never applies a command"),
    (["--action-delay-ms", "10000"], "is not shorter than an episode of Pendulum-v1"),
    (["--env", "MountainCarContinuous-v0", "--action-delay-ms", "5"], "has no control period"),
])
def test_bad_training_perturbations_fail_with_one_line(tmp_path, trainer, args, message):
    result = trainer("gym", "--steps", "10", *args, "--out", str(tmp_path / "run"), "--no-progress")
    assert result.returncode == 2 and message in result.stderr and "Traceback" not in result.stderr, result.stderr
    assert not (tmp_path / "run").exists()


def test_bags_noise_perturbs_each_batch_by_the_datas_std_and_leaves_the_data_clean():
    import torch

    from ddpg_ros.ddpg.replay import ReplayBuffer
    from trainer.bags_loop import BatchObservationNoise

    rng = np.random.default_rng(0)
    scale = np.array([0.1, 1.0, 10.0])
    replay = ReplayBuffer(3, 1, 5000, 4096, seed=0)
    states = rng.standard_normal((5000, 3)) * scale
    replay.add_batch(states, np.zeros((5000, 1)), np.zeros(5000), states, np.zeros(5000))
    noise = BatchObservationNoise(0.3, seed=0)
    noise.fit(replay.obs[:len(replay)])
    clean = replay.sample()
    clean_obs, clean_next = clean.obs.clone(), clean.next_obs.clone()
    noisy = noise(clean)
    added, added_next = (noisy.obs - clean_obs).numpy(), (noisy.next_obs - clean_next).numpy()
    np.testing.assert_allclose(added.std(axis=0) / scale, 0.3, rtol=0.05)
    assert abs(np.corrcoef(added[:, 1], added_next[:, 1])[0, 1]) < 0.05  # two readings, two noises
    assert torch.equal(replay.obs[:5000], torch.as_tensor(states, dtype=torch.float32))


def test_trainer_bags_records_its_noise_and_a_resume_keeps_it(tmp_path, trainer):
    from helpers.bags_support import reacher_bag

    bag, out = reacher_bag(tmp_path / "bag"), tmp_path / "run"
    common = ["bags", str(bag), "--env", "Reacher-v5", "--batch-size", "64", "--export-every", "50", "--out", str(out), "--no-progress"]
    result = trainer(*common, "--updates", "100", "--obs-noise", "0.3")
    assert result.returncode == 0, result.stderr
    expected = {"obs_noise": 0.3, "max_action_delay_ms": 0.0, "drop_rate": 0.0}
    assert json.loads((out / "summary.json").read_text())["training_perturbation"] == expected
    assert load_training(out / "checkpoint.safetensors")[2]["perturbation"] == expected
    changed = trainer(*common, "--updates", "200", "--resume", str(out / "checkpoint.safetensors"), "--obs-noise", "0.1")
    assert changed.returncode == 2 and "--resume goes on with it" in changed.stderr, changed.stderr
    negative = trainer("bags", str(bag), "--obs-noise", "-1", "--out", str(tmp_path / "other"), "--no-progress")
    assert negative.returncode == 2 and "--obs-noise must be >= 0" in negative.stderr, negative.stderr


def test_the_last_action_follows_the_observation_normalised_and_zero_at_each_start():
    from ddpg_ros.envs import LastActionInObservation, make_env

    env = LastActionInObservation(make_env("Pendulum-v1"))  # bounds +-2: the action 1.0 is 0.5
    assert env.observation_space.shape == (4,)
    first, _ = env.reset(seed=0)
    assert first[3] == 0.0
    after, *_ = env.step(np.array([1.0]))
    clipped, *_ = env.step(np.array([-7.0]))
    assert after[3] == 0.5 and clipped[3] == -1.0
    assert env.reset(seed=1)[0][3] == 0.0


def test_policy_node_composes_the_last_action_as_training_did(tmp_path, trainer):
    """The same grid live (policy_node composing the vector from the actions it sends) and
    in-process (envs.LastActionInObservation): the same returns to rounding."""
    from helpers.ros_testing import live_and_in_process_grids, make_checkpoint

    actor = make_checkpoint(tmp_path / "actor.safetensors", "Pendulum-v1", last_action_in_observation=True)
    live, in_process = live_and_in_process_grids(trainer, actor, tmp_path, "--action-delay-ms", "0", "100",
                                                 "--episodes", "2")
    for got, expected in zip(live["cells"], in_process["cells"]):
        assert got["return_mean"] == pytest.approx(expected["return_mean"], rel=1e-3), (got, expected)


def test_an_actor_trained_on_its_last_action_says_so_everywhere(tmp_path, trainer):
    import onnxruntime

    from ddpg_ros.ddpg.checkpoint import load_policy

    out = tmp_path / "run"
    common = ["gym", "--env", "Pendulum-v1", "--eval-every", "200", "--eval-episodes", "1", "--learning-starts", "100",
              "--out", str(out), "--no-progress"]
    assert trainer(*common, "--steps", "200", "--last-action-in-observation").returncode == 0
    actor, meta = load_policy(out / "actor.safetensors")
    assert meta.config.last_action_in_observation and (meta.obs_dim, meta.input_dim) == (3, 4)
    assert actor.obs_dim == 4  # what the network takes: the observation and the last action
    assert trainer("eval", str(out / "actor.safetensors"), "--episodes", "1").returncode == 0
    exported = trainer("export", str(out / "actor.safetensors"), "--onnx", str(tmp_path / "a.onnx"))
    assert exported.returncode == 0, exported.stderr
    (graph_input,) = onnxruntime.InferenceSession(str(tmp_path / "a.onnx")).get_inputs()
    assert graph_input.shape[1] == 4
    resumed = trainer(*common, "--steps", "400", "--resume", str(out / "checkpoint.safetensors"))
    assert resumed.returncode == 0, resumed.stderr
    assert load_policy(out / "actor.safetensors")[1].config.last_action_in_observation
    bags = trainer("bags", str(tmp_path), "--resume", str(out / "checkpoint.safetensors"), "--out", str(tmp_path / "b"))
    assert bags.returncode == 2 and "takes the last action in its observation" in bags.stderr, bags.stderr
