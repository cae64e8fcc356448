"""`trainer`: train DDPG in-process on gymnasium (`gym`), offline from bags (`bags`), evaluate a policy file (`eval`), or export it to ONNX (`export`).

Every bad input is reported as `trainer: error: ...` with exit status 2, before
anything on disk is touched.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from ddpg_ros.ddpg.checkpoint import CheckpointError, load_policy, load_training
from ddpg_ros.ddpg.config import NOISE_KINDS, PRESETS, make_config
from ddpg_ros.envs import EnvError, env_for_actor, make_env
from ddpg_ros.malloc_tuning import keep_freed_memory
from ddpg_ros.run_files import CURVE_CSV, POLICY_FILE, TRAINING_FILE


def add_algorithm_options(parser: argparse.ArgumentParser) -> None:
    """DDPG options shared by every training subcommand; unset ones take the preset's value."""
    g = parser.add_argument_group("algorithm (defaults: the preset's)")
    g.add_argument("--preset", choices=sorted(PRESETS), default="modern",
                   help="paper: Lillicrap et al. 2015 (400-300, batch norm, OU); modern: 256-256 as in SB3/CleanRL")
    g.add_argument("--noise", choices=NOISE_KINDS, help="exploration noise")
    g.add_argument("--noise-sigma", type=float, help="action-noise sigma in the normalised action space")
    g.add_argument("--param-noise-delta", type=float, help="target action distance of parameter noise")
    g.add_argument("--hidden", type=int, nargs="+", help="hidden layer widths, e.g. --hidden 256 256")
    g.add_argument("--batch-norm", action=argparse.BooleanOptionalAction, default=None)
    g.add_argument("--actor-lr", type=float)
    g.add_argument("--critic-lr", type=float)
    g.add_argument("--critic-weight-decay", type=float)
    g.add_argument("--gamma", type=float)
    g.add_argument("--tau", type=float)
    g.add_argument("--batch-size", type=int)
    g.add_argument("--buffer-size", type=int)
    g.add_argument("--learning-starts", type=int, help="uniform random actions before the first update")
    g.add_argument("--algo", choices=("ddpg", "td3"), help="ddpg (default), or td3: twin critics, target policy "
                                                            "smoothing 0.2 clipped at 0.5, the actor every 2 updates")
    g.add_argument("--bc-alpha", type=float, help="behaviour regularisation of TD3+BC: actor loss "
                                                  "-alpha/mean|Q| Q(s, pi(s)) + (pi(s) - a)^2 (2.5 in the paper; 0 = off)")
    g.add_argument("--threads", type=int, help="torch intra-op threads (default: torch's)")


def config_from_args(args: argparse.Namespace):
    network = {}
    if args.hidden:
        network["hidden"] = tuple(args.hidden)
    if args.batch_norm is not None:
        network["batch_norm"] = args.batch_norm
    if getattr(args, "normalize_observations", False):
        network["normalize_observations"] = True
    last_action = True if getattr(args, "last_action_in_observation", False) else None
    return make_config(
        args.preset, network=network or None, noise=args.noise, noise_sigma=args.noise_sigma,
        param_noise_delta=args.param_noise_delta, actor_lr=args.actor_lr, critic_lr=args.critic_lr,
        critic_weight_decay=args.critic_weight_decay, gamma=args.gamma, tau=args.tau,
        batch_size=args.batch_size, buffer_size=args.buffer_size, learning_starts=args.learning_starts,
        algo=args.algo, bc_alpha=args.bc_alpha, last_action_in_observation=last_action,
    )


def _check_out_dir(out: Path, overwrite: bool, resuming: bool) -> None:
    existing = [n for n in (CURVE_CSV, POLICY_FILE, TRAINING_FILE) if (out / n).exists()]
    if existing and not (overwrite or resuming):
        raise FileExistsError(
            f"--out {out} already holds a run ({', '.join(existing)}); pass --overwrite, --resume, or another --out"
        )


def cmd_gym(args: argparse.Namespace) -> int:
    import torch

    from trainer.gym_loop import train_gym

    if args.threads:
        torch.set_num_threads(args.threads)
    agent, start_step, perturbation = None, 0, _training_perturbation(args)
    if args.resume:
        agent, meta, progress = load_training(args.resume)
        if meta.env_id != args.env:
            raise CheckpointError(f"{args.resume} was trained on {meta.env_id}, not --env {args.env}")
        config, start_step = meta.config, int(progress.get("step", 0))
        if start_step >= args.steps:
            raise ValueError(f"{args.resume} is already at step {start_step}; --steps {args.steps} adds nothing")
        perturbation = _resumed_perturbation(args, progress, perturbation)
    else:
        config = config_from_args(args)
    env = make_env(args.env)  # fail on a bad env id or perturbation before anything is written
    try:
        _check_training_perturbation(env, perturbation)
    finally:
        env.close()
    _check_out_dir(args.out, args.overwrite, resuming=args.resume is not None)
    result = train_gym(
        args.env, args.steps, config, args.out, seed=args.seed, eval_every=args.eval_every,
        eval_episodes=args.eval_episodes, agent=agent, start_step=start_step, progress=not args.no_progress,
        tensorboard=args.tensorboard, perturbation=perturbation,
    )
    print(f"final noise-free return {result.eval_return_mean:.2f} +- {result.eval_return_std:.2f} "
          f"over {args.eval_episodes} episodes; {result.steps_per_s:.0f} steps/s; outputs in {args.out}")
    return 0


def _training_perturbation(args: argparse.Namespace):
    from ddpg_ros.perturbation import TrainingPerturbation

    return TrainingPerturbation(args.obs_noise, args.action_delay_ms, args.drop_rate)


def _resumed_perturbation(args: argparse.Namespace, progress: dict, asked):
    """The perturbation a resumed run trained under: the checkpoint's; options that say
    otherwise are an error, not a silent change of what the run learns from."""
    from ddpg_ros.perturbation import TrainingPerturbation

    saved = TrainingPerturbation.from_dict(progress.get("perturbation", {}))
    if asked.active and asked != saved:
        raise ValueError(f"{args.resume} trained under {saved.to_dict()}; --resume goes on with it, "
                         f"so leave out the perturbation options (--obs-noise, ...)")
    return saved


def _check_training_perturbation(env, perturbation) -> None:
    from trainer.robustness import check_grid

    check_grid(env, [perturbation.obs_noise], [perturbation.max_action_delay_ms], [perturbation.drop_rate])
    if perturbation.drop_rate == 1:
        raise ValueError("--drop-rate 1 never applies a command: nothing to learn from")


def _check_bag_args(args: argparse.Namespace) -> None:
    if not args.paths and args.watch is None:
        raise ValueError("give bag PATHs to train from, or --watch DIR")
    missing = [str(p) for p in args.paths if not p.exists()]
    if missing:
        raise ValueError(f"no such bag: {', '.join(missing)}")
    if args.max_updates_per_transition is not None and not args.max_updates_per_transition > 0:
        raise ValueError("--max-updates-per-transition must be > 0")


def _bags_start(args: argparse.Namespace):
    """(agent or None, config, training meta or None, progress, perturbation) for a new or a
    resumed `trainer bags`."""
    from ddpg_ros.perturbation import TrainingPerturbation

    asked = TrainingPerturbation(obs_noise=args.obs_noise)
    if not asked.obs_noise >= 0:
        raise ValueError(f"--obs-noise must be >= 0, got {asked.obs_noise:g}")
    if not args.resume:
        return None, config_from_args(args), None, {}, asked
    agent, meta, progress = load_training(args.resume)
    if meta.config.last_action_in_observation:
        raise CheckpointError(f"{args.resume} takes the last action in its observation; trainer bags does not "
                              f"compose that from bags (train it with trainer gym)")
    if int(progress.get("update", 0)) >= args.updates:
        raise ValueError(f"{args.resume} is already at update {progress.get('update')}; "
                         f"--updates {args.updates} adds nothing")
    return agent, meta.config, meta, progress, _resumed_perturbation(args, progress, asked)


def _problems(ingestor) -> str:
    return "".join(f"\n  {p}" for p in ingestor.stats.problems)


def _read_bags_first(args: argparse.Namespace, paths: list[Path]):
    """(ingestor, what it read, env id): the bags are read before anything is written, so bad
    ones are reported, and the env id comes from the data (header.frame_id) unless --env names it."""
    from ddpg_ros.bags import BagIngestor, Transitions, has_bag_data
    from trainer.bags_loop import NoDataError, env_id_of

    logging.getLogger("ddpg_ros.bags").addHandler(logging.NullHandler())  # problems are printed by the loop
    ingestor = BagIngestor(paths)
    watching = args.watch is not None
    data = ingestor.poll(final=not watching) if not watching or any(map(has_bag_data, paths)) else Transitions.empty()
    env_id = args.env or env_id_of(ingestor)
    if env_id is None:
        if not watching:
            raise NoDataError(f"no observations/actions in {', '.join(map(str, args.paths))}{_problems(ingestor)}")
        raise ValueError(f"--watch {args.watch} holds no data yet: name the env with --env{_problems(ingestor)}")
    return ingestor, data, env_id


def _read_logs_first(args: argparse.Namespace):
    """(ingestor, what it read, env id) for --interface: a robot's log of standard topics."""
    from ddpg_ros.ros.interface_file import check_against_actor, load_interface
    from trainer.robot_logs import LogReadOptions, RobotLogIngestor

    if not args.env:
        raise ValueError("--interface needs --env: the gymnasium env whose actor is trained (its sizes and bounds)")
    if args.watch is not None:
        raise ValueError("--interface reads finished logs; --watch is for the loop's own bags")
    if (args.reward is None) == (args.reward_topic is None):
        raise ValueError("--interface needs a reward: --reward MODULE:FUNCTION or --reward-topic TOPIC (one of them)")
    if args.episode_gap is not None and not args.episode_gap > 0:
        raise ValueError("--episode-gap must be > 0 seconds")
    env = make_env(args.env)
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    env.close()
    interface = load_interface(args.interface)
    check_against_actor(interface, obs_dim, act_dim)
    options = LogReadOptions(interface, reward=args.reward, reward_topic=args.reward_topic,
                             episode_gap_s=args.episode_gap, episode_topic=args.episode_topic)
    ingestor = RobotLogIngestor(list(args.paths), options, act_dim)
    data = ingestor.poll()
    print(f"trainer: {ingestor.stats.summary()}" + _problems(ingestor), flush=True)
    return ingestor, data, args.env


def cmd_bags(args: argparse.Namespace) -> int:
    import torch

    from trainer.bags_loop import BagsRunOptions, BagsTrainer, NoDataError, check_bag_dims

    _check_bag_args(args)
    if args.threads:
        torch.set_num_threads(args.threads)
    agent, config, meta, progress, perturbation = _bags_start(args)
    paths = list(args.paths) + ([args.watch] if args.watch is not None else [])
    ingestor, data, env_id = _read_logs_first(args) if args.interface else _read_bags_first(args, paths)
    if meta is not None and meta.env_id != env_id:
        raise CheckpointError(f"{args.resume} was trained on {meta.env_id}, the bags / --env are {env_id}")
    env = make_env(env_id)  # fail on a bad env id before anything is written
    dims = (env.observation_space.shape[0], env.action_space.shape[0])
    env.close()
    check_bag_dims(ingestor, env_id, dims)
    if args.watch is None and len(data) < config.batch_size:
        raise NoDataError(f"{len(data)} usable transitions in {', '.join(map(str, args.paths))}; "
                          f"a batch needs {config.batch_size}{_problems(ingestor)}")
    _check_out_dir(args.out, args.overwrite, resuming=args.resume is not None)
    options = BagsRunOptions(
        updates=args.updates, export_every=args.export_every, eval_every=args.eval_every or 0,
        eval_episodes=args.eval_episodes, log_every=args.log_every, seed=args.seed, watch=args.watch is not None,
        poll_every_s=args.poll_every, max_updates_per_transition=args.max_updates_per_transition,
        target_return=args.target_return, time_limit_s=args.time_limit, progress=not args.no_progress,
        tensorboard=args.tensorboard, perturbation=perturbation,
    )
    trainer = BagsTrainer(paths, args.out, config, env_id, options, agent=agent,
                          start_update=int(progress.get("update", 0)), start_exports=int(progress.get("exports", 0)),
                          ingestor=ingestor, preloaded=data)
    result = trainer.run()
    final = (f"; final noise-free return {result.eval_return_mean:.2f} +- {result.eval_return_std:.2f}"
             if result.eval_return_mean is not None else "")
    print(f"stopped ({result.stopped_by}) after {result.updates} updates on {result.transitions} transitions "
          f"({result.updates_per_s:.0f} updates/s){final}; {result.exports} actor exports; outputs in {args.out}",
          flush=True)
    return 130 if result.stopped_by == "interrupted" else 0


def check_actor_fits(path: Path, meta, env) -> None:
    """CheckpointError when the actor in `path` (its `meta`) has other sizes than `env`."""
    if env.observation_space.shape != (meta.obs_dim,) or env.action_space.shape != (meta.act_dim,):
        raise CheckpointError(f"{path} is for obs {meta.obs_dim} / act {meta.act_dim}, {env.spec.id} has "
                              f"{env.observation_space.shape[0]} / {env.action_space.shape[0]}")


def cmd_eval(args: argparse.Namespace) -> int:
    import numpy as np

    from ddpg_ros.ddpg.policy import Policy
    from trainer.evaluation import episode_returns

    actor, meta = load_policy(args.checkpoint)
    policy = Policy(actor, meta)
    env = make_env(args.env or meta.env_id)
    check_actor_fits(args.checkpoint, meta, env)
    returns = episode_returns(env_for_actor(env, meta.config), policy, range(args.seed, args.seed + args.episodes))
    print(f"{env.spec.id}: return {np.mean(returns):.2f} +- {np.std(returns):.2f} over {args.episodes} episodes")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from trainer.export import export_onnx

    result = export_onnx(args.checkpoint, args.onnx, samples=args.check_samples)
    print(f"wrote {result.path} ({result.size_bytes / 1e3:.0f} kB): observation in, action in env units out; "
          f"onnxruntime against torch over {result.samples} random observations: largest difference "
          f"{result.max_abs_difference:.2g}")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from trainer.compare import load_runs, plot_curves, table

    runs = load_runs(args.runs)
    print(table(runs))
    if args.plot is not None:
        plot_curves(runs, args.plot)
        print(f"wrote {args.plot}")
    return 0


def cmd_robustness(args: argparse.Namespace) -> int:
    import itertools
    import json

    from ddpg_ros.atomic import atomic_write_text
    from ddpg_ros.ddpg.policy import Policy
    from ddpg_ros.perturbation import Perturbation
    from trainer.robustness import check_grid, plot_grid, run_grid

    actor, meta = load_policy(args.actor)
    env_id = args.env or meta.env_id
    env = make_env(env_id)
    try:
        check_actor_fits(args.actor, meta, env)
        check_grid(env, args.obs_noise, args.action_delay_ms, args.drop_rate)
        episode_steps = env.spec.max_episode_steps or 1000
    finally:
        env.close()
    cells = [Perturbation(n, d, p) for n, d, p in itertools.product(args.obs_noise, args.action_delay_ms, args.drop_rate)]
    live = None
    if args.live is not None:
        from trainer.robustness_live import ACTION_TIMEOUT_S, LiveLoop

        live = LiveLoop(args.actor, env_id, args.episodes, args.seed, args.live, episode_steps)
    result = run_grid(Policy(actor, meta), args.actor, env_id, cells, args.episodes, args.seed,
                      args.obs_noise_absolute, progress=not args.no_progress, live=live)
    atomic_write_text(args.json, json.dumps(result, indent=2) + "\n")
    plot_grid(result, args.plot)
    print(f"{env_id}: nominal return {result['nominal']['return_mean']:.1f} +- {result['nominal']['return_std']:.1f}"
          + (f" live, {result['nominal_in_process']['return_mean']:.1f} +- "
             f"{result['nominal_in_process']['return_std']:.1f} in-process" if live else ""))
    for c in result["cells"]:
        print(f"  noise {c['obs_noise']:<6g} delay {c['action_delay_ms']:>6g} ms  drop {c['drop_rate']:<5g}  "
              f"return {c['return_mean']:9.1f} +- {c['return_std']:.1f}")
    if live is not None and result["deadline_misses"]:
        print(f"warning: {result['deadline_misses']} live steps missed the {ACTION_TIMEOUT_S:g} s action timeout "
              f"and held the last action; see the logs in {args.live}")
    print(f"wrote {args.json} and {args.plot}")
    return 0


def cmd_interface(args: argparse.Namespace) -> int:
    from ddpg_ros.atomic import atomic_write_text
    from ddpg_ros.ros.interface_file import dump_interface
    from ddpg_ros.ros.env_interface import interface_for_env

    text = dump_interface(interface_for_env(args.env))
    if args.out is None:
        print(text, end="")
        return 0
    atomic_write_text(args.out, text)
    print(f"wrote {args.out}: policy_node --ros-args -p interface:={args.out} -p checkpoint:=... "
          f"reads joint_states and commands forward_command_controller/commands")
    return 0


def _add_run_options(parser: argparse.ArgumentParser, default_out: Path, progress_help: str) -> None:
    """The run folder and progress options every training subcommand has."""
    parser.add_argument("--out", type=Path, default=default_out, help="run folder")
    parser.add_argument("--overwrite", action="store_true", help="replace a run already in --out")
    parser.add_argument("--resume", type=Path, help="training checkpoint to continue from")
    parser.add_argument("--no-progress", action="store_true", help=progress_help)
    parser.add_argument("--tensorboard", type=Path, metavar="DIR",
                        help="TensorBoard scalars (eval/mean_reward, rollout/ep_rew_mean, train/critic_loss, ...) "
                             "into DIR/<run folder name>_<n>")


def _add_bags_parser(sub) -> None:
    bags_p = sub.add_parser("bags", help="offline from rosbag2/MCAP bags; --watch: the actor-learner loop")
    bags_p.add_argument("paths", type=Path, nargs="*", metavar="PATH",
                        help="bag directories, .mcap files, or folders of bag directories")
    bags_p.add_argument("--watch", type=Path, metavar="DIR",
                        help="keep reading new data from DIR (a bag or a folder of bags) while training")
    bags_p.add_argument("--env", help="gymnasium id (default: the env id recorded in the bags)")
    bags_p.add_argument("--interface", type=Path, metavar="FILE.yaml",
                        help="a robot's log: compose observations and read actions from standard topics as this "
                             "policy_node interface file says (needs --env and a reward)")
    bags_p.add_argument("--reward", metavar="MODULE:FUNCTION",
                        help="--interface: f(obs, action, next_obs) -> reward | (reward, terminated); "
                             "MODULE:FUNCTION or path/file.py:FUNCTION (ready-made: trainer.rewards:half_cheetah, "
                             "hopper, walker2d, inverted_pendulum)")
    bags_p.add_argument("--reward-topic", metavar="TOPIC",
                        help="--interface: the reward as std_msgs/Float64 or Float32 messages on this topic")
    bags_p.add_argument("--episode-gap", type=float, metavar="S",
                        help="--interface: a pause in the commands longer than this ends an episode "
                             "(default: five control periods)")
    bags_p.add_argument("--episode-topic", metavar="TOPIC", help="--interface: each message here ends an episode")
    bags_p.add_argument("--normalize-observations", action="store_true",
                        help="standardise states by the dataset's mean and std (saved with the networks: "
                             "policy_node, trainer eval and the ONNX export apply them)")
    bags_p.add_argument("--obs-noise", type=float, default=0.0, metavar="S",
                        help="robust training: Gaussian noise on each batch's states, S x each dimension's std "
                             "over the data (a delay has to be in the data: sim_node's inject_delay_ms)")
    bags_p.add_argument("--updates", type=int, default=10_000, help="total gradient updates")
    bags_p.add_argument("--export-every", type=int, default=1000, help="updates between actor exports")
    bags_p.add_argument("--eval-every", type=int, help="updates between noise-free evaluations (default: none)")
    bags_p.add_argument("--eval-episodes", type=int, default=5)
    bags_p.add_argument("--log-every", type=int, default=500, help="updates between learning statistics")
    bags_p.add_argument("--seed", type=int, default=0)
    bags_p.add_argument("--poll-every", type=float, default=1.0, help="--watch: seconds between looks for new data")
    bags_p.add_argument("--max-updates-per-transition", type=float,
                        help="--watch: wait for data beyond this many updates per transition ingested")
    bags_p.add_argument("--target-return", type=float, help="stop once the evaluation mean reaches this")
    bags_p.add_argument("--time-limit", type=float, help="stop after this many seconds")
    _add_run_options(bags_p, Path("runs/bags"), "no progress bar; statistics as lines")
    add_algorithm_options(bags_p)
    bags_p.set_defaults(func=cmd_bags)


def _add_robustness_parser(sub) -> None:
    p = sub.add_parser("robustness", help="noise-free return over a grid of observation noise, action delay and drops")
    p.add_argument("actor", type=Path, help="a policy file (actor.safetensors)")
    p.add_argument("--env", help="default: the env id in the actor's metadata")
    p.add_argument("--obs-noise", type=float, nargs="+", default=[0.0], metavar="S",
                   help="Gaussian observation noise, S x each dimension's std over the nominal episodes")
    p.add_argument("--obs-noise-absolute", action="store_true", help="--obs-noise in the observation's raw units")
    p.add_argument("--action-delay-ms", type=float, nargs="+", default=[0.0], metavar="D",
                   help="the previous action holds for the first D ms of each step")
    p.add_argument("--drop-rate", type=float, nargs="+", default=[0.0], metavar="P",
                   help="probability that a step holds the last applied action instead (a deadline miss)")
    p.add_argument("--episodes", type=int, default=10, help="episodes per cell (the same seeds in every cell)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path, default=Path("robustness.json"))
    p.add_argument("--plot", type=Path, default=Path("robustness.png"))
    p.add_argument("--live", type=Path, metavar="DIR",
                   help="run every cell through sim_node + policy_node (lockstep, the cell as sim_node's "
                        "obs_noise, inject_delay_ms, drop_rate), their logs in DIR")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_robustness)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="trainer", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    gym_p = sub.add_parser("gym", help="Algorithm 1 in-process on a gymnasium env")
    gym_p.add_argument("--env", default="Pendulum-v1", help="gymnasium id with a Box action space")
    gym_p.add_argument("--steps", type=int, default=20_000, help="total environment steps")
    gym_p.add_argument("--seed", type=int, default=0)
    gym_p.add_argument("--eval-every", type=int, default=5000, help="steps between noise-free evaluations")
    gym_p.add_argument("--eval-episodes", type=int, default=10)
    robust = gym_p.add_argument_group("robust training (the evaluations stay unperturbed; "
                                      "see trainer robustness)")
    robust.add_argument("--obs-noise", type=float, default=0.0, metavar="S",
                        help="Gaussian noise on what the actor sees, S x each dimension's std so far")
    robust.add_argument("--action-delay-ms", type=float, default=0.0, metavar="D",
                        help="each episode the previous action holds for the first d ms of every step, "
                             "d drawn uniformly from [0, D]")
    robust.add_argument("--drop-rate", type=float, default=0.0, metavar="P",
                        help="probability that a step holds the last applied action instead")
    robust.add_argument("--last-action-in-observation", action="store_true",
                        help="the actor sees the observation followed by its last action (the checkpoint says so: "
                             "policy_node, trainer eval and trainer robustness compose the same)")
    _add_run_options(gym_p, Path("runs/gym"), "no progress bar")
    add_algorithm_options(gym_p)
    gym_p.set_defaults(func=cmd_gym)

    _add_bags_parser(sub)

    eval_p = sub.add_parser("eval", help="noise-free episodes of a policy file")
    eval_p.add_argument("checkpoint", type=Path)
    eval_p.add_argument("--env", help="default: the env id in the checkpoint")
    eval_p.add_argument("--episodes", type=int, default=10)
    eval_p.add_argument("--seed", type=int, default=0)
    eval_p.set_defaults(func=cmd_eval)

    export_p = sub.add_parser("export", help="the actor as an ONNX graph (actions in env units), checked with onnxruntime")
    export_p.add_argument("checkpoint", type=Path, help="a policy file (actor.safetensors)")
    export_p.add_argument("--onnx", type=Path, required=True, metavar="FILE", help="the .onnx file to write")
    export_p.add_argument("--check-samples", type=int, default=1000, help="random observations to compare on")
    export_p.set_defaults(func=cmd_export)

    interface_p = sub.add_parser("interface", help="the policy_node interface file that feeds an env's actor "
                                                   "from joint_states and commands forward_command_controller")
    interface_p.add_argument("--env", required=True, help="a gymnasium MuJoCo id (HalfCheetah-v5, Hopper-v5, ...)")
    interface_p.add_argument("--out", type=Path, metavar="FILE", help="write here (default: print)")
    interface_p.set_defaults(func=cmd_interface)

    _add_robustness_parser(sub)

    compare_p = sub.add_parser("compare", help="a table of several run folders and their curves in one PNG")
    compare_p.add_argument("runs", type=Path, nargs="+", metavar="RUN", help="run folders (with summary.json)")
    compare_p.add_argument("--plot", type=Path, metavar="FILE.png", help="the learning curves, one line per run")
    compare_p.set_defaults(func=cmd_compare)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    for name in ("steps", "eval_every", "eval_episodes", "episodes", "updates", "export_every", "log_every",
                 "check_samples"):
        if getattr(args, name, 1) is not None and getattr(args, name, 1) < 1:
            parser.error(f"--{name.replace('_', '-')} must be at least 1")
    keep_freed_memory()
    try:
        return args.func(args)
    except (EnvError, CheckpointError, FileExistsError, ValueError) as exc:
        parser.exit(2, f"trainer: error: {exc}\n")


if __name__ == "__main__":
    sys.exit(main())
