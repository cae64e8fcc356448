"""Algorithm 1 in-process on a gymnasium env

`trainer gym` trains one agent on one env, evaluating it noise-free every --eval-every steps;
the robust-training options perturb what it explores with, never what it is evaluated on.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ddpg_ros.ddpg.checkpoint import CheckpointError, load_training
from ddpg_ros.ddpg.device import resolve_device
from ddpg_ros.envs import make_env, same_env
from ddpg_ros.errors import OptionError
from ddpg_ros.randomization import RandomizedEnv, RandomizeError
from ddpg_ros.task.task_file import is_task_path, read_randomize_file, read_task_file
from trainer.video import check_renderable, prepare_gl
from trainer.commands.options import (
    Count, actor_publisher, add_algorithm_options, add_run_options, check_out_dir, check_resumed_precision,
    config_from_args, resumed_perturbation, show_progress, use_threads,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--env", default="Pendulum-v1",
                        help="gymnasium id with a Box action space, or a task file (.yaml: docs/tasks.md)")
    parser.add_argument("--steps", type=int, action=Count, default=20_000, help="total environment steps")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-every", type=int, action=Count, default=5000,
                        help="steps between noise-free evaluations")
    parser.add_argument("--eval-episodes", type=int, action=Count, default=10)
    robust = parser.add_argument_group("robust training (the evaluations stay unperturbed; "
                                       "see trainer robustness)")
    robust.add_argument("--obs-noise", type=float, default=0.0, metavar="S",
                        help="Gaussian noise on what the actor sees, S x each dimension's std so far")
    robust.add_argument("--action-delay-ms", type=float, default=0.0, metavar="D",
                        help="each episode the previous action holds for the first d ms of every step, "
                             "d drawn uniformly from [0, D]")
    robust.add_argument("--drop-rate", type=float, default=0.0, metavar="P",
                        help="probability that a step holds the last applied action instead")
    robust.add_argument("--randomize", type=Path, default=None, metavar="FILE",
                        help="a YAML file holding a randomize: section (docs/tasks.md: mass, friction, damping, "
                             "actuator_gain, action_delay, observation_noise), drawn into the exploring env's model "
                             "at each reset from the episode's seed; replaces a task file's own section")
    robust.add_argument("--last-action-in-observation", action="store_true",
                        help="the actor sees the observation followed by its last action (the checkpoint says so: "
                             "policy_node, trainer eval and trainer robustness compose the same)")
    add_run_options(parser, Path("runs/gym"), "no progress bar")
    add_algorithm_options(parser)


def main(args: argparse.Namespace) -> int:
    if args.video:
        prepare_gl()  # before mujoco is imported, which reads MUJOCO_GL once
    from trainer.gym_loop import train_gym  # lazy: matplotlib and mujoco (see trainer/commands/)
    from trainer.run_options import GymRunOptions

    use_threads(args)
    device = resolve_device(args.device)
    agent, config, start_step, perturbation, randomization = _start(args, device)
    _check_env(args.env, perturbation, randomization, args.randomize, args.video)
    check_out_dir(args.out, args.overwrite, resuming=args.resume is not None)
    options = GymRunOptions(
        steps=args.steps, seed=args.seed, eval_every=args.eval_every, eval_episodes=args.eval_episodes,
        progress=show_progress(args), tensorboard=args.tensorboard, perturbation=perturbation, device=device,
        randomization=randomization, video=args.video,
    )
    with actor_publisher(args) as publisher:
        result = train_gym(args.env, config, args.out, options, agent=agent, start_step=start_step,
                           actor_publisher=publisher)
    stopped = "stopped (interrupted); " if result.interrupted else ""
    print(f"{stopped}final noise-free return {result.eval_return_mean:.2f} +- {result.eval_return_std:.2f} "
          f"over {args.eval_episodes} episodes; {result.steps_per_s:.0f} steps/s; outputs in {args.out}")
    return args.stop_status if result.interrupted else 0


def _start(args: argparse.Namespace, device):
    """(agent or None, config, first step, perturbation, randomization) of a new or a resumed run
    (its agent on `device`)."""
    from ddpg_ros.perturbation import TrainingPerturbation  # lazy: mujoco (see trainer/commands/)

    asked = TrainingPerturbation(args.obs_noise, args.action_delay_ms, args.drop_rate)
    randomization = _randomization(args)
    if not args.resume:
        return None, config_from_args(args), 0, asked, randomization
    agent, meta, progress = load_training(args.resume, device)
    check_resumed_precision(args, meta.config)
    if not same_env(meta.env_id, args.env):
        raise CheckpointError(f"{args.resume} was trained on {meta.env_id}, not --env {args.env}")
    start_step = int(progress.get("step", 0))
    if start_step >= args.steps:
        raise OptionError(f"{args.resume} is already at step {start_step}; --steps {args.steps} adds nothing")
    if randomization != meta.randomize:
        trained = "the nominal model" if meta.randomize is None else f"randomize {meta.randomize.to_dict()}"
        raise OptionError(f"{args.resume} trained on {trained}; --resume goes on with it, so give the same "
                          "task and --randomize")
    return agent, meta.config, start_step, resumed_perturbation(args, progress, asked), randomization


def _randomization(args: argparse.Namespace):
    """The exploring env's randomize section: --randomize FILE's, else a task file's own, else None."""
    if args.randomize is not None:
        return read_randomize_file(args.randomize)
    return read_task_file(args.env).randomize if is_task_path(args.env) else None


def _check_env(env_id: str, perturbation, randomization, randomize_file: Path | None, video: bool) -> None:
    """Fail on a bad env id, perturbation or randomize section (its names in the model), or
    --video of an env MuJoCo does not render, before anything is written."""
    from trainer.robustness import check_grid  # lazy: mujoco (see trainer/commands/)

    env = make_env(env_id)
    try:
        if video:
            check_renderable(env, env_id)
        check_grid(env, [perturbation.obs_noise], [perturbation.max_action_delay_ms], [perturbation.drop_rate])
        if randomization is not None:
            try:
                RandomizedEnv(env, randomization)
            except RandomizeError as exc:  # a task's own section was checked as the task was made
                raise RandomizeError(f"--randomize {randomize_file}: {exc}") from None
        if perturbation.drop_rate == 1:
            raise OptionError("--drop-rate 1 never applies a command: nothing to learn from")
    finally:
        env.close()
