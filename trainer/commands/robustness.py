"""noise-free return over a grid of observation noise, action delay, drops and model scales

`trainer robustness ACTOR --obs-noise 0 0.1 --action-delay-ms 0 10 --drop-rate 0 0.2
--mass-scale 0.5 1 2` runs the same episodes in every cell of the grid, writes the returns as
JSON and a plot; `--live` runs each cell through sim_node and policy_node instead of in-process.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ddpg_ros.atomic import atomic_write_text
from ddpg_ros.ddpg.checkpoint import load_policy
from ddpg_ros.ddpg.policy import Policy
from ddpg_ros.envs import make_env
from trainer.commands.options import Count, check_actor_fits, show_progress


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("actor", type=Path, help="a policy file (actor.safetensors)")
    parser.add_argument("--env", help="default: the env id in the actor's metadata")
    parser.add_argument("--obs-noise", type=float, nargs="+", default=[0.0], metavar="S",
                        help="Gaussian observation noise, S x each dimension's std over the nominal episodes")
    parser.add_argument("--obs-noise-absolute", action="store_true",
                        help="--obs-noise in the observation's raw units")
    parser.add_argument("--action-delay-ms", type=float, nargs="+", default=[0.0], metavar="D",
                        help="the previous action holds for the first D ms of each step")
    parser.add_argument("--drop-rate", type=float, nargs="+", default=[0.0], metavar="P",
                        help="probability that a step holds the last applied action instead (a deadline miss)")
    for option, what in (("--mass-scale", "every body's mass and inertia"), ("--friction-scale", "every geom's "
                         "sliding friction"), ("--gain-scale", "every actuator's force (the motors' strength)")):
        parser.add_argument(option, type=float, nargs="+", default=[1.0], metavar="F",
                            help=f"{what} times F, the whole model (MuJoCo envs); each factor crossed with "
                                 "--action-delay-ms at the smallest noise and drop")
    parser.add_argument("--full-product", action="store_true",
                        help="every combination of all six axes (default: noise x delay x drop on the nominal "
                             "model, then each scale axis x delay)")
    parser.add_argument("--episodes", type=int, action=Count, default=10,
                        help="episodes per cell (the same seeds in every cell)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=Path("robustness.json"))
    parser.add_argument("--plot", type=Path, default=Path("robustness.png"))
    parser.add_argument("--live", type=Path, metavar="DIR",
                        help="run every cell through sim_node + policy_node (lockstep, the cell as sim_node's "
                             "obs_noise, inject_delay_ms, drop_rate, mass_scale, friction_scale, gain_scale), "
                             "their logs in DIR")
    parser.add_argument("--no-progress", action="store_true")


def main(args: argparse.Namespace) -> int:
    # lazy: the perturbed envs load mujoco (see trainer/commands/)
    from trainer.robustness import check_grid, check_scales, make_cells, plot_grid, run_grid
    from trainer.robustness_live import ACTION_TIMEOUT_S, LiveLoop

    actor, meta = load_policy(args.actor)
    env_id = args.env or meta.env_id
    env = make_env(env_id)
    try:
        check_actor_fits(args.actor, meta, env)
        check_grid(env, args.obs_noise, args.action_delay_ms, args.drop_rate)
        scales = {"mass": args.mass_scale, "friction": args.friction_scale, "actuator_gain": args.gain_scale}
        check_scales(env, scales)
        episode_steps = env.spec.max_episode_steps or 1000
    finally:
        env.close()
    cells = make_cells(args.obs_noise, args.action_delay_ms, args.drop_rate, scales, args.full_product)
    live = None
    if args.live is not None:
        live = LiveLoop(args.actor, env_id, args.episodes, args.seed, args.live, episode_steps)
    result = run_grid(Policy(actor, meta), args.actor, env_id, cells, args.episodes, args.seed,
                      args.obs_noise_absolute, progress=show_progress(args), live=live,
                      scale_grid="full product" if args.full_product else "each scale x delay")
    atomic_write_text(args.json, json.dumps(result, indent=2) + "\n")
    plot_grid(result, args.plot)
    _print_grid(env_id, result, live is not None)
    if live is not None and result["deadline_misses"]:
        print(f"warning: {result['deadline_misses']} live steps missed the {ACTION_TIMEOUT_S:g} s action timeout "
              f"and held the last action; see the logs in {args.live}")
    print(f"wrote {args.json} and {args.plot}")
    return 0


def _print_grid(env_id: str, result: dict, live: bool) -> None:
    """The nominal return (live and in-process with --live) and each cell's, one line each."""
    nominal = result["nominal"]
    print(f"{env_id}: nominal return {nominal['return_mean']:.1f} +- {nominal['return_std']:.1f}"
          + (f" live, {result['nominal_in_process']['return_mean']:.1f} +- "
             f"{result['nominal_in_process']['return_std']:.1f} in-process" if live else ""))
    for c in result["cells"]:
        scales = (f"mass x{c['mass_scale']:<4g} friction x{c['friction_scale']:<4g} gain x{c['gain_scale']:<4g}  "
                  if "mass_scale" in c else "")
        print(f"  noise {c['obs_noise']:<6g} delay {c['action_delay_ms']:>6g} ms  drop {c['drop_rate']:<5g}  {scales}"
              f"return {c['return_mean']:9.1f} +- {c['return_std']:.1f}")
