"""What several commands share: the DDPG options and run folder of the two training commands,
and the checks of what the options name, each made before anything is written."""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path

import torch

from ddpg_ros.ddpg.checkpoint import CheckpointError
from ddpg_ros.ddpg.config import NOISE_KINDS, PRECISIONS, PRESETS, DDPGConfig, make_config
from ddpg_ros.ddpg.device import DEVICES
from ddpg_ros.envs import task_change
from ddpg_ros.errors import OptionError
from ddpg_ros.run_files import CURVE_CSV, POLICY_FILE, TRAINING_FILE
from ddpg_ros.signing import KeyFileError, load_signing_key
from trainer.interrupts import INTERRUPTED, is_exit_status


class Count(argparse.Action):
    """`action=Count` (with `type=int`): an option that counts something (steps, episodes,
    updates, samples), refused below 1 as it is parsed, in the command's usage and one line
    `trainer: error: --NAME must be at least 1` (trainer.cli.TrainerParser.error)."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, value: int,
                 option_string: str | None = None) -> None:
        if value < 1:
            parser.error(f"{option_string} must be at least 1")
        setattr(namespace, self.dest, value)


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
    g.add_argument("--precision", choices=PRECISIONS, help="the update's matmuls: fp32 (default), or bf16 under "
                   "torch.autocast with float32 weights and optimiser state; fast only with AMX, AVX-512 BF16 or a GPU")
    g.add_argument("--threads", type=int, help="torch intra-op threads (default: torch's)")
    g.add_argument("--device", choices=DEVICES, default="auto",
                   help="where the networks, optimisers and each replay sample live (auto: cuda where torch sees "
                        "one, else cpu); checkpoints and exported actors are CPU tensors either way")


def config_from_args(args: argparse.Namespace) -> DDPGConfig:
    """The preset of --preset with every algorithm option the command line sets."""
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
        precision=args.precision,
    )


def use_threads(args: argparse.Namespace) -> None:
    """--threads, when given, as torch's intra-op thread count."""
    if args.threads is not None and args.threads < 1:
        raise OptionError(f"--threads must be at least 1, got {args.threads}")
    if args.threads:
        torch.set_num_threads(args.threads)


def show_progress(args: argparse.Namespace) -> bool:
    """The progress bar: unless --no-progress, and only where tqdm draws it (stderr) is a terminal:
    in a log its carriage-return updates pile up on one line (17 kB in an 8000-step trainer gym
    log). What it would show is printed as lines either way (evaluations; trainer bags' statistics)."""
    return not args.no_progress and sys.stderr.isatty()


def add_run_options(parser: argparse.ArgumentParser, default_out: Path, progress_help: str) -> None:
    """The run folder and progress options every training subcommand has."""
    parser.add_argument("--out", type=Path, default=default_out, help="run folder")
    parser.add_argument("--overwrite", action="store_true", help="replace a run already in --out")
    parser.add_argument("--resume", type=Path, help="training checkpoint to continue from")
    parser.add_argument("--no-progress", action="store_true", help=progress_help)
    parser.add_argument("--tensorboard", type=Path, metavar="DIR",
                        help="TensorBoard scalars (eval/mean_reward, rollout/ep_rew_mean, train/critic_loss, ...) "
                             "into DIR/<run folder name>_<n>")
    parser.add_argument("--video", action="store_true",
                        help="at each evaluation that sets a new best, a clip of its first episode in "
                             "videos/eval-<step or update>.mp4 (MuJoCo envs; rendered offscreen, MUJOCO_GL=egl by "
                             "default), and with --tensorboard as eval/video")
    parser.add_argument("--publish-actor", metavar="TOPIC",
                        help="also publish each actor exported as a ddpg_ros_msgs/Policy on TOPIC (reliable, transient "
                             "local: a policy_node with -p actor_topic:=TOPIC takes it, started late too); needs ROS 2")
    parser.add_argument("--signing-key", type=_signing_key, metavar="FILE",
                        help="--publish-actor: sign each actor with this private key (NAME.key of `trainer keys`), for "
                             "a policy_node whose trusted_keys holds NAME.pub; without it actors go out unsigned")
    parser.add_argument("--stop-status", type=_exit_status, default=INTERRUPTED, metavar="N",
                        help="exit status of a run stopped by SIGINT (Ctrl-C) once it has saved its outputs, and of "
                             "one stopped while starting (default 130, a shell's for a Ctrl-C; the fleet launch "
                             "passes 0: a stop it asks for is a clean finish)")


def _exit_status(text: str) -> int:
    if not is_exit_status(text):
        raise argparse.ArgumentTypeError(f"an exit status is an integer from 0 to 255, got {text!r}")
    return int(text)


def _signing_key(path: str):
    """--signing-key's ddpg_ros.signing.SigningKey, read as the option is parsed: a bad key file is
    one line and exit 2 before anything runs (argparse keeps an ArgumentTypeError's message)."""
    try:
        return load_signing_key(path)
    except KeyFileError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def actor_publisher(args: argparse.Namespace) -> contextlib.AbstractContextManager:
    """The run's trainer.actor_publisher.ActorPublisher with --publish-actor (closed as the `with`
    ends), else None; rclpy is imported only here, only then."""
    if not args.publish_actor:
        if args.signing_key is not None:
            raise OptionError("--signing-key signs what --publish-actor publishes: give --publish-actor TOPIC too")
        return contextlib.nullcontext()
    try:
        from trainer.actor_publisher import ActorPublisher
    except ImportError as exc:
        raise OptionError(f"--publish-actor needs ROS 2 (rclpy and ddpg_ros_msgs), which this Python lacks: {exc}") \
            from None
    signing_key = args.signing_key
    publisher = ActorPublisher(args.publish_actor, signing_key)
    signed = (f"signed by key {signing_key.key_id}" if signing_key else "unsigned (no --signing-key), which a "
              "policy_node with trusted_keys refuses (trainer keys makes a key pair)")
    if publisher.versions is not None and publisher.versions.newest:
        signed += (f", versions above {publisher.versions.newest}, the newest this key signed before "
                   f"({publisher.versions.path})")
    print(f"trainer: publishing each exported actor on {publisher.resolved_topic} (ddpg_ros_msgs/Policy), {signed}",
          flush=True)
    return publisher


def check_out_dir(out: Path, overwrite: bool, resuming: bool) -> None:
    """OptionError when --out already holds a run that neither --overwrite nor --resume claims."""
    existing = [n for n in (CURVE_CSV, POLICY_FILE, TRAINING_FILE) if (out / n).exists()]
    if existing and not (overwrite or resuming):
        raise OptionError(
            f"--out {out} already holds a run ({', '.join(existing)}); pass --overwrite, --resume, or another --out"
        )


def resumed_perturbation(args: argparse.Namespace, progress: dict, asked):
    """The perturbation a resumed run trained under: the checkpoint's; options that say
    otherwise are an error, not a silent change of what the run learns from."""
    from ddpg_ros.perturbation import TrainingPerturbation  # lazy: it loads mujoco (see trainer/commands/)

    saved = TrainingPerturbation.from_dict(progress.get("perturbation", {}))
    if asked.active and asked != saved:
        raise OptionError(f"{args.resume} trained under {saved.to_dict()}; --resume goes on with it, "
                         f"so leave out the perturbation options (--obs-noise, ...)")
    return saved


def check_resumed_precision(args: argparse.Namespace, config: DDPGConfig) -> None:
    """A resumed run goes on in the precision its checkpoint trained in: a --precision that says
    otherwise is an error, not an option silently dropped."""
    if args.precision is not None and args.precision != config.precision:
        raise OptionError(f"{args.resume} trained with --precision {config.precision}; --resume goes on with it, "
                          f"so leave out --precision {args.precision}")


def check_actor_fits(path: Path, meta, env) -> None:
    """CheckpointError when the actor in `path` (its `meta`) has other sizes than `env`; a warning
    when `env` is a task that changed since the actor was trained on it."""
    if env.observation_space.shape != (meta.obs_dim,) or env.action_space.shape != (meta.act_dim,):
        raise CheckpointError(f"{path} is for obs {meta.obs_dim} / act {meta.act_dim}, {env.spec.id} has "
                              f"{env.observation_space.shape[0]} / {env.action_space.shape[0]}")
    changed = task_change(env, meta.task_digest)
    if changed:
        print(f"trainer: warning: {changed}", file=sys.stderr)
