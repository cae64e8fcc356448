"""offline from rosbag2/MCAP bags; --watch: the actor-learner loop

`trainer bags PATH...` trains from what the loop's recorder wrote (or, with --interface, from a
robot's log of standard topics); `--watch DIR` keeps reading the bags the loop is writing while it
trains, and exports the actor that policy_node reloads. The bags are read, and every problem in
them reported, before anything is written.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ddpg_ros.ddpg.checkpoint import CheckpointError, load_training
from ddpg_ros.ddpg.device import resolve_device
from ddpg_ros.envs import make_env, same_env
from ddpg_ros.errors import OptionError
from ddpg_ros.interface.file import check_against_actor, load_interface
from trainer.video import check_renderable, prepare_gl
from trainer.commands.options import (
    Count, actor_publisher, add_algorithm_options, add_run_options, check_out_dir, check_resumed_precision,
    config_from_args, resumed_perturbation, show_progress, use_threads,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("paths", type=Path, nargs="*", metavar="PATH",
                        help="bag directories, .mcap files, or folders of bag directories")
    parser.add_argument("--watch", type=Path, metavar="DIR",
                        help="keep reading new data from DIR (a bag or a folder of bags) while training")
    parser.add_argument("--env", help="gymnasium id or task file (default: the env id recorded in the bags)")
    _add_interface_options(parser)
    parser.add_argument("--normalize-observations", action="store_true",
                        help="standardise states by the dataset's mean and std (saved with the networks: "
                             "policy_node, trainer eval and the ONNX export apply them)")
    parser.add_argument("--obs-noise", type=float, default=0.0, metavar="S",
                        help="robust training: Gaussian noise on each batch's states, S x each dimension's std "
                             "over the data (a delay has to be in the data: sim_node's inject_delay_ms)")
    parser.add_argument("--updates", type=int, action=Count, default=10_000, help="total gradient updates")
    parser.add_argument("--export-every", type=int, action=Count, default=1000, help="updates between actor exports")
    parser.add_argument("--eval-every", type=int, action=Count,
                        help="updates between noise-free evaluations (default: none)")
    parser.add_argument("--eval-episodes", type=int, action=Count, default=5)
    parser.add_argument("--log-every", type=int, action=Count, default=500, help="updates between learning statistics")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--poll-every", type=float, default=1.0, help="--watch: seconds between looks for new data")
    parser.add_argument("--max-updates-per-transition", type=float,
                        help="--watch: wait for data beyond this many updates per transition ingested")
    parser.add_argument("--target-return", type=float, help="stop once the evaluation mean reaches this")
    parser.add_argument("--time-limit", type=float, help="stop after this many seconds")
    add_run_options(parser, Path("runs/bags"), "no progress bar; statistics as lines")
    add_algorithm_options(parser)


def _add_interface_options(parser: argparse.ArgumentParser) -> None:
    """--interface and what reading a robot's log with it needs."""
    parser.add_argument("--interface", type=Path, metavar="FILE.yaml",
                        help="a robot's log: compose observations and read actions from standard topics as this "
                             "policy_node interface file says (needs --env and a reward)")
    parser.add_argument("--reward", metavar="MODULE:FUNCTION",
                        help="--interface: f(obs, action, next_obs) -> reward | (reward, terminated); "
                             "MODULE:FUNCTION or path/file.py:FUNCTION (ready-made: trainer.rewards:half_cheetah, "
                             "hopper, walker2d, inverted_pendulum)")
    parser.add_argument("--reward-topic", metavar="TOPIC",
                        help="--interface: the reward as std_msgs/Float64 or Float32 messages on this topic")
    parser.add_argument("--episode-gap", type=float, metavar="S",
                        help="--interface: a pause in the commands longer than this ends an episode "
                             "(default: five control periods)")
    parser.add_argument("--episode-topic", metavar="TOPIC", help="--interface: each message here ends an episode")


def main(args: argparse.Namespace) -> int:
    if args.video:
        prepare_gl()  # before mujoco is imported, which reads MUJOCO_GL once
    # lazy: the bag readers, matplotlib and mujoco (see trainer/commands/)
    from trainer.bags_data import NoDataError, check_bag_dims
    from trainer.bags_loop import BagsTrainer
    from trainer.run_options import BagsRunOptions

    _check_paths(args)
    use_threads(args)
    device = resolve_device(args.device)
    agent, config, meta, progress, perturbation = _start(args, device)
    paths = list(args.paths) + ([args.watch] if args.watch is not None else [])
    ingestor, data, env_id = _read_logs_first(args) if args.interface else _read_bags_first(args, paths)
    if meta is not None and not same_env(meta.env_id, env_id):
        raise CheckpointError(f"{args.resume} was trained on {meta.env_id}, the bags / --env are {env_id}")
    env = make_env(env_id)  # fail on a bad env id (or one --video cannot render) before anything is written
    dims = (env.observation_space.shape[0], env.action_space.shape[0])
    try:
        if args.video:
            check_renderable(env, env_id)
    finally:
        env.close()
    check_bag_dims(ingestor, env_id, dims)
    if args.watch is None and len(data) < config.batch_size:
        raise NoDataError(f"{len(data)} usable transitions in {', '.join(map(str, args.paths))}; "
                          f"a batch needs {config.batch_size}{_problems(ingestor)}")
    check_out_dir(args.out, args.overwrite, resuming=args.resume is not None)
    options = BagsRunOptions(
        updates=args.updates, export_every=args.export_every, eval_every=args.eval_every or 0,
        eval_episodes=args.eval_episodes, log_every=args.log_every, seed=args.seed, watch=args.watch is not None,
        poll_every_s=args.poll_every, max_updates_per_transition=args.max_updates_per_transition,
        target_return=args.target_return, time_limit_s=args.time_limit, progress=show_progress(args),
        tensorboard=args.tensorboard, perturbation=perturbation, device=device, video=args.video,
    )
    with actor_publisher(args) as publisher:
        trainer = BagsTrainer(paths, args.out, config, env_id, options, agent=agent,
                              start_update=int(progress.get("update", 0)),
                              start_exports=int(progress.get("exports", 0)), ingestor=ingestor, preloaded=data,
                              actor_publisher=publisher)
        result = trainer.run()
    final = (f"; final noise-free return {result.eval_return_mean:.2f} +- {result.eval_return_std:.2f}"
             if result.eval_return_mean is not None else "")
    print(f"stopped ({result.stopped_by}) after {result.updates} updates on {result.transitions} transitions "
          f"({result.updates_per_s:.0f} updates/s){final}; {result.exports} actor exports; outputs in {args.out}",
          flush=True)
    return args.stop_status if result.stopped_by == "interrupted" else 0


def _check_paths(args: argparse.Namespace) -> None:
    if not args.paths and args.watch is None:
        raise OptionError("give bag PATHs to train from, or --watch DIR")
    missing = [str(p) for p in args.paths if not p.exists()]
    if missing:
        raise OptionError(f"no such bag: {', '.join(missing)}")
    if args.max_updates_per_transition is not None and not args.max_updates_per_transition > 0:
        raise OptionError("--max-updates-per-transition must be > 0")
    if args.video and not args.eval_every:
        raise OptionError("--video records the evaluations that set a new best: give --eval-every N too")


def _start(args: argparse.Namespace, device):
    """(agent or None, config, training meta or None, progress, perturbation) of a new or a
    resumed run (its agent on `device`)."""
    from ddpg_ros.perturbation import TrainingPerturbation  # lazy: mujoco (see trainer/commands/)

    asked = TrainingPerturbation(obs_noise=args.obs_noise)
    if not asked.obs_noise >= 0:
        raise OptionError(f"--obs-noise must be >= 0, got {asked.obs_noise:g}")
    if not args.resume:
        return None, config_from_args(args), None, {}, asked
    agent, meta, progress = load_training(args.resume, device)
    check_resumed_precision(args, meta.config)
    if meta.config.last_action_in_observation:
        raise CheckpointError(f"{args.resume} takes the last action in its observation; trainer bags does not "
                              f"compose that from bags (train it with trainer gym)")
    if int(progress.get("update", 0)) >= args.updates:
        raise OptionError(f"{args.resume} is already at update {progress.get('update')}; "
                         f"--updates {args.updates} adds nothing")
    return agent, meta.config, meta, progress, resumed_perturbation(args, progress, asked)


def _problems(ingestor) -> str:
    return "".join(f"\n  {p}" for p in ingestor.stats.problems)


def _read_bags_first(args: argparse.Namespace, paths: list[Path]):
    """(ingestor, what it read, env id): the bags are read before anything is written, so bad
    ones are reported, and the env id comes from the data (header.frame_id) unless --env names it."""
    from ddpg_ros.bags import BagIngestor, Transitions, has_bag_data  # lazy: see main
    from trainer.bags_data import NoDataError, env_id_of

    ingestor = BagIngestor(paths)
    watching = args.watch is not None
    data = ingestor.poll(final=not watching) if not watching or any(map(has_bag_data, paths)) else Transitions.empty()
    env_id = args.env or env_id_of(ingestor)
    if env_id is None:
        if not watching:
            raise NoDataError(f"no observations/actions in {', '.join(map(str, args.paths))}{_problems(ingestor)}")
        raise OptionError(f"--watch {args.watch} holds no data yet: name the env with --env{_problems(ingestor)}")
    return ingestor, data, env_id


def _read_logs_first(args: argparse.Namespace):
    """(ingestor, what it read, env id) for --interface: a robot's log of standard topics."""
    from trainer.robot_logs import LogReadOptions, RobotLogIngestor  # lazy: see main

    if not args.env:
        raise OptionError("--interface needs --env: the gymnasium env whose actor is trained (its sizes and bounds)")
    if args.watch is not None:
        raise OptionError("--interface reads finished logs; --watch is for the loop's own bags")
    if (args.reward is None) == (args.reward_topic is None):
        raise OptionError("--interface needs a reward: --reward MODULE:FUNCTION or --reward-topic TOPIC (one of them)")
    if args.episode_gap is not None and not args.episode_gap > 0:
        raise OptionError("--episode-gap must be > 0 seconds")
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

