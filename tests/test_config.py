"""ddpg_ros.ddpg.config: the presets, the networks each builds, and every algorithm option of
`trainer gym` in the config its checkpoint saves."""

import argparse

import pytest
from torch import nn

from ddpg_ros.ddpg.checkpoint import load_policy, load_training
from ddpg_ros.ddpg.config import PRESETS, DDPGConfig, make_config
from ddpg_ros.ddpg.networks import Actor, Critic, perturbable_parameters
from ddpg_ros.perturbation import TrainingPerturbation
from ddpg_ros.run_files import POLICY_FILE, TRAINING_FILE


def test_paper_preset_is_lillicrap_section_7():
    c = make_config("paper")
    assert c.network.hidden == (400, 300) and c.network.batch_norm and c.network.critic_action_layer == 1
    assert (c.actor_lr, c.critic_lr, c.critic_weight_decay, c.tau, c.batch_size) == (1e-4, 1e-3, 1e-2, 1e-3, 64)
    assert c.noise == "ou" and c.noise_sigma == 0.2 and c.ou_theta == 0.15
    critic = Critic(3, 2, c.network)
    # The action joins at the second layer: its input is 400 state features + 2 actions.
    assert critic.after[0][0].in_features == 402
    assert any(isinstance(m, nn.BatchNorm1d) for m in critic.before.modules())
    assert not any(isinstance(m, nn.BatchNorm1d) for m in critic.after.modules())
    actor = Actor(3, 2, c.network)
    assert sum(isinstance(m, nn.BatchNorm1d) for m in actor.modules()) == 3  # input + 2 hidden
    final = [m for m in actor.modules() if isinstance(m, nn.Linear)][-1]
    assert final.weight.abs().max() <= 3e-3 and critic.head.weight.abs().max() <= 3e-3


def test_modern_preset_has_no_batch_norm_and_param_noise_brings_layer_norm():
    modern = make_config("modern")
    assert modern.network.hidden == (256, 256) and not modern.network.batch_norm
    # Final layers keep torch's fan-in init, as CleanRL and SB3 do: +-1/sqrt(256), not +-3e-3.
    head = Critic(3, 1, modern.network).head
    assert 3e-3 < head.weight.abs().max() <= 1 / 16
    actor = Actor(3, 1, make_config("modern", noise="param").network)
    assert any(isinstance(m, nn.LayerNorm) for m in actor.modules())
    assert all(p.dim() in (1, 2) for p in perturbable_parameters(actor))
    assert len(perturbable_parameters(actor)) == 6  # 3 linear layers, weight + bias


def test_bad_preset_and_noise_are_refused():
    with pytest.raises(ValueError, match="unknown preset"):
        make_config("fancy")
    with pytest.raises(ValueError, match="unknown noise"):
        make_config("modern", noise="pink")


# Every option of `trainer gym`, each either recorded in the run's checkpoint (RECORDED) or not
# an algorithm option (NOT_RECORDED): a new option in neither fails the test below until it is
# recorded or said to be of the run. RECORDED: option -> (its words on the command line, where
# the checkpoint keeps the value, the value). --preset paper: the other values differ from the
# paper preset's (and --preset from the default's), so a value that is not passed on shows.
RECORDED = {
    "--preset": (("--preset", "paper"), "config.preset", "paper"),
    "--noise": (("--noise", "param"), "config.noise", "param"),
    "--noise-sigma": (("--noise-sigma", "0.3"), "config.noise_sigma", 0.3),
    "--param-noise-delta": (("--param-noise-delta", "0.1"), "config.param_noise_delta", 0.1),
    "--hidden": (("--hidden", "16", "8"), "config.network.hidden", (16, 8)),
    "--batch-norm": (("--no-batch-norm",), "config.network.batch_norm", False),
    "--actor-lr": (("--actor-lr", "2e-4"), "config.actor_lr", 2e-4),
    "--critic-lr": (("--critic-lr", "2e-3"), "config.critic_lr", 2e-3),
    "--critic-weight-decay": (("--critic-weight-decay", "1e-3"), "config.critic_weight_decay", 1e-3),
    "--gamma": (("--gamma", "0.9"), "config.gamma", 0.9),
    "--tau": (("--tau", "0.01"), "config.tau", 0.01),
    "--batch-size": (("--batch-size", "8"), "config.batch_size", 8),
    "--buffer-size": (("--buffer-size", "1000"), "config.buffer_size", 1000),
    "--learning-starts": (("--learning-starts", "8"), "config.learning_starts", 8),
    "--algo": (("--algo", "td3"), "config.algo", "td3"),
    "--bc-alpha": (("--bc-alpha", "0.5"), "config.bc_alpha", 0.5),
    "--precision": (("--precision", "bf16"), "config.precision", "bf16"),
    "--last-action-in-observation": (("--last-action-in-observation",), "config.last_action_in_observation", True),
    # The robust-training options are the run's perturbation, which --resume goes on with.
    "--obs-noise": (("--obs-noise", "0.05"), "perturbation.obs_noise", 0.05),
    "--action-delay-ms": (("--action-delay-ms", "10"), "perturbation.max_action_delay_ms", 10.0),
    "--drop-rate": (("--drop-rate", "0.1"), "perturbation.drop_rate", 0.1),
}
NOT_RECORDED = {
    "--help": "argparse's",
    # What the run is (summary.json has them), not how it learns; the test gives its own.
    "--env": "run", "--steps": "run", "--seed": "run", "--eval-every": "run", "--eval-episodes": "run",
    # Where and how the run writes.
    "--out": "output", "--overwrite": "output", "--resume": "output", "--no-progress": "output",
    "--tensorboard": "output", "--publish-actor": "output", "--signing-key": "output",
    "--stop-status": "output", "--video": "output",
    # Recorded, as the metadata's randomize and summary.json's: test_randomization runs it on a MuJoCo env.
    "--randomize": "recorded elsewhere",
    # Where the same arithmetic runs: a checkpoint holds CPU tensors either way (test_device).
    "--threads": "compute", "--device": "compute",
}


def gym_options() -> set[str]:
    """Each option of `trainer gym` by its first long name (--batch-norm for --no-batch-norm)."""
    from trainer.cli import build_parser

    subcommands = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return {next(s for s in action.option_strings if s.startswith("--"))
            for action in subcommands.choices["gym"]._actions if action.option_strings}


def saved_value(saved: dict, path: str):
    value = saved
    for i, name in enumerate(path.split(".")):
        value = value[name] if i == 0 else getattr(value, name)
    return value


def test_every_algorithm_option_of_trainer_gym_is_in_the_checkpoint(tmp_path, trainer):
    options = gym_options()
    assert options - set(RECORDED) - set(NOT_RECORDED) == set(), "options neither recorded nor said not to be"
    assert set(RECORDED) | set(NOT_RECORDED) <= options, "options in these tables that trainer gym no longer has"
    defaults = {"config": PRESETS["paper"], "perturbation": TrainingPerturbation()}
    for option, (_, path, value) in RECORDED.items():
        default = DDPGConfig().preset if option == "--preset" else saved_value(defaults, path)
        assert value != default, f"{option} {value!r} is its default: the test would not see it dropped"
    out = tmp_path / "run"
    words = [word for option_words, _, _ in RECORDED.values() for word in option_words]
    # 24 steps, one update per step from step 8 on, one evaluation episode: a second or two.
    result = trainer("gym", "--steps", "24", "--eval-every", "24", "--eval-episodes", "1", "--out", str(out),
                     "--no-progress", *words)
    assert result.returncode == 0, result.stderr
    _, meta, progress = load_training(out / TRAINING_FILE)
    saved = {"config": meta.config, "perturbation": TrainingPerturbation.from_dict(progress["perturbation"])}
    wrong = {option: saved_value(saved, path) for option, (_, path, value) in RECORDED.items()
             if saved_value(saved, path) != value}
    assert not wrong, f"options given, and not what the checkpoint says: {wrong}"
    assert load_policy(out / POLICY_FILE)[1].config == meta.config  # what policy_node runs was trained so
