"""Our DDPG against Stable-Baselines3's on the same env, budget, seeds and hyper-parameters.

Both run one after the other in this process, with the modern preset's settings
(256-256, batch 256, lr 3e-4, tau 0.005, Gaussian noise 0.1, uniform random actions
for --learning-starts steps). Prints each run's final noise-free return, training
wall-clock and environment steps per second, the ratios, and the floor: the update
steps per second of a bare loop of our update step, with no environment at all.

    pip install -e '.[bench]'
    python benchmarks/compare_sb3.py --env HalfCheetah-v5 --steps 100000 --seeds 0

`--ours-noise gaussian param` also trains ours with adaptive parameter-space noise
(which SB3 lacks); the speed ratio is always ours-gaussian against SB3, like for like.
`--precision fp32 bf16` also trains each of ours with bf16 matmuls (`trainer --precision`),
compared with its fp32 run over the same seeds; `--hidden` sets both implementations' widths.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import sys

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.learner_speed import bare_update  # noqa: E402
from ddpg_ros.ddpg.config import make_config  # noqa: E402
from ddpg_ros.envs import make_env  # noqa: E402
from ddpg_ros.malloc_tuning import keep_freed_memory  # noqa: E402
from trainer.evaluation import EVAL_SEED_OFFSET, episode_returns  # noqa: E402
from trainer.gym_loop import train_gym  # noqa: E402
from trainer.run_options import GymRunOptions  # noqa: E402

BF16_SUFFIX = "-bf16"


def run_ours(env_id: str, steps: int, seed: int, config, eval_episodes: int) -> dict:
    with tempfile.TemporaryDirectory() as out:
        result = train_gym(env_id, config, Path(out), GymRunOptions(
            steps=steps, seed=seed, eval_every=steps, eval_episodes=eval_episodes, progress=False))
    return {"return": result.eval_return_mean, "return_std": result.eval_return_std,
            "wall_s": result.train_wall_s, "steps_per_s": steps / result.train_wall_s}


def sb3_model(env_id: str, steps: int, seed: int, config):
    """SB3's DDPG on `env_id` with `config`'s settings, as ours trains with them (benchmarks/seeds.py too)."""
    from stable_baselines3 import DDPG
    from stable_baselines3.common.noise import NormalActionNoise

    env = make_env(env_id)
    act_dim = env.action_space.shape[0]
    return DDPG(
        "MlpPolicy", env, learning_rate=config.actor_lr, buffer_size=min(config.buffer_size, steps),
        learning_starts=config.learning_starts, batch_size=config.batch_size, tau=config.tau,
        gamma=config.gamma, train_freq=1, gradient_steps=1,
        # SB3 adds the noise to the action scaled to [-1, 1], where ours adds it too.
        action_noise=NormalActionNoise(np.zeros(act_dim), np.full(act_dim, config.noise_sigma)),
        policy_kwargs={"net_arch": list(config.network.hidden)}, seed=seed, device="cpu", verbose=0,
    )


def run_sb3(env_id: str, steps: int, seed: int, config, eval_episodes: int) -> dict:
    model = sb3_model(env_id, steps, seed, config)
    start = time.perf_counter()
    model.learn(total_timesteps=steps)
    wall = time.perf_counter() - start
    first = seed + EVAL_SEED_OFFSET  # the same evaluation seeds as trainer.evaluation.evaluate
    returns = episode_returns(make_env(env_id), lambda obs: model.predict(obs, deterministic=True)[0],
                              range(first, first + eval_episodes))
    return {"return": float(np.mean(returns)), "return_std": float(np.std(returns)),
            "wall_s": wall, "steps_per_s": steps / wall}


def update_floor(env_id: str, config, updates: int) -> float:
    """Update steps per second of our update step alone, on a full buffer of random data."""
    step = bare_update(env_id, config)
    for _ in range(50):
        step()
    start = time.perf_counter()
    for _ in range(updates):
        step()
    return updates / (time.perf_counter() - start)


def summarise(rows: list[dict], floor: float | None) -> None:
    """The per-run table, then per implementation: mean return over seeds and steps/s."""
    print(f"{'impl':<20}{'seed':>5}{'return':>12}{'+-':>9}{'wall_s':>10}{'steps/s':>10}")
    for r in rows:
        print(f"{r['impl']:<20}{r['seed']:>5}{r['return']:>12.1f}{r['return_std']:>9.1f}"
              f"{r['wall_s']:>10.1f}{r['steps_per_s']:>10.1f}")
    print()
    names = list(dict.fromkeys(r["impl"] for r in rows))
    returns = {n: np.array([r["return"] for r in rows if r["impl"] == n]) for n in names}
    speed = {n: float(np.mean([r["steps_per_s"] for r in rows if r["impl"] == n])) for n in names}
    for name in names:
        spread = returns[name].std(ddof=1) if len(returns[name]) > 1 else float("nan")
        of_floor = f" = {speed[name] / floor:.0%} of the floor" if floor else ""
        print(f"{name:<20} return over {len(returns[name])} seeds: {returns[name].mean():8.1f} +- {spread:6.1f} "
              f"(std), {speed[name]:6.1f} steps/s{of_floor}")
    if floor:
        print(f"floor (bare update loop): {floor:.1f} updates/s")
    for name in names:
        # A bf16 run against its fp32 twin, every run of ours against SB3.
        for reference in {name.removesuffix(BF16_SUFFIX), "sb3"} - {name}:
            if reference in returns:
                print_difference(name, returns[name], reference, returns[reference])
    if "sb3" in speed and "ours-gaussian" in speed:
        print(f"steps/s ratio ours-gaussian/sb3: {speed['ours-gaussian'] / speed['sb3']:.2f}x")


def print_difference(name: str, returns: np.ndarray, reference: str, reference_returns: np.ndarray) -> None:
    if len(returns) > 1 and len(reference_returns) > 1:
        # Seeds vary far more than runs of one seed: judge the difference against its standard error.
        stderr = np.sqrt(returns.var(ddof=1) / len(returns) + reference_returns.var(ddof=1) / len(reference_returns))
        print(f"return {name} - {reference}: {returns.mean() - reference_returns.mean():+.1f} "
              f"(standard error of the difference {stderr:.1f})")


def plot(rows: list[dict], floor: float | None, path: Path, title: str) -> None:
    """Final return per seed and steps/s per run, one column per implementation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(dict.fromkeys(r["impl"] for r in rows))
    fig, (ax_return, ax_speed) = plt.subplots(1, 2, figsize=(10, 4), dpi=110)
    for x, name in enumerate(names):
        mine = [r for r in rows if r["impl"] == name]
        for ax, key in ((ax_return, "return"), (ax_speed, "steps_per_s")):
            values = [r[key] for r in mine]
            ax.scatter([x] * len(values), values, alpha=0.7)
            ax.hlines(np.mean(values), x - 0.25, x + 0.25, color="black")
        for r in mine:
            ax_return.annotate(f"s{r['seed']}", (x, r["return"]), xytext=(6, -3), textcoords="offset points",
                               fontsize=7)
    if floor:
        ax_speed.axhline(floor, color="grey", linestyle="--", label=f"floor {floor:.0f} updates/s")
        ax_speed.legend(loc="upper right")
    for ax, label in ((ax_return, "final noise-free return"), (ax_speed, "environment steps/s")):
        ax.set_xticks(range(len(names)), names)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="HalfCheetah-v5")
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--learning-starts", type=int, default=10_000)
    parser.add_argument("--floor-updates", type=int, default=2000, help="0: do not measure the floor")
    parser.add_argument("--threads", type=int, help="torch threads for both (default: torch's)")
    parser.add_argument("--ours-noise", nargs="*", default=["gaussian"], choices=["gaussian", "ou", "param"],
                        help="exploration noises to train ours with (each a run per seed; none: SB3 only)")
    parser.add_argument("--precision", nargs="+", default=["fp32"], choices=["fp32", "bf16"],
                        help="the update's arithmetic for ours (each a run per noise and seed)")
    parser.add_argument("--hidden", type=int, nargs="+", default=[256, 256], help="both implementations' widths")
    parser.add_argument("--sb3", action=argparse.BooleanOptionalAction, default=True,
                        help="also train SB3 (--no-sb3: ours only)")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    parser.add_argument("--plot", type=Path, help="also plot returns and steps/s into this PNG")
    parser.add_argument("--from-json", type=Path, nargs="+", metavar="JSON",
                        help="train nothing: summarise (and --plot) the figures of earlier --json files")
    return parser


def implementations(args: argparse.Namespace, config) -> list[tuple]:
    """(name, run function, config) of each implementation to train: ours per noise and
    precision, then SB3 with `config` (the modern preset's, Gaussian noise 0.1, as ours-gaussian)."""
    network = {"hidden": tuple(args.hidden)}
    runs = [(f"ours-{noise}" + (BF16_SUFFIX if precision == "bf16" else ""), run_ours,
             make_config("modern", noise=noise, noise_sigma=0.1 if noise != "ou" else 0.2,
                         learning_starts=args.learning_starts, network=network, precision=precision))
            for noise in args.ours_noise for precision in args.precision]
    if args.sb3:
        runs.append(("sb3", run_sb3, config))
    return runs


def main() -> None:
    args = build_parser().parse_args()

    if args.from_json:
        saved = [json.loads(path.read_text()) for path in args.from_json]
        rows = [r for s in saved for r in s["runs"]]
        floors = [s["floor_updates_per_s"] for s in saved if s.get("floor_updates_per_s")]
        floor = float(np.mean(floors)) if floors else None
        summarise(rows, floor)
        if args.plot:
            plot(rows, floor, args.plot, f"{args.env}: {' vs '.join(dict.fromkeys(r['impl'] for r in rows))}")
        return

    if args.threads:
        torch.set_num_threads(args.threads)
    # The trainer's malloc tuning (ddpg_ros.malloc_tuning), for both implementations alike: this
    # compares the code of the two, not their allocators.
    keep_freed_memory()
    config = make_config("modern", learning_starts=args.learning_starts, network={"hidden": tuple(args.hidden)})
    runs = implementations(args, config)
    rows = []
    for seed in args.seeds:
        for name, run, run_config in runs:
            print(f"[{name}] {args.env} seed {seed}: {args.steps} steps ...", flush=True)
            figures = run(args.env, args.steps, seed, run_config, args.eval_episodes)
            rows.append({"impl": name, "seed": seed, **figures})
            print(f"[{name}] return {figures['return']:.1f}, {figures['steps_per_s']:.1f} steps/s", flush=True)
            if args.json:  # after every run, so a long benchmark that dies keeps what it measured
                args.json.write_text(json.dumps({"runs": rows}, indent=2))
    floor = update_floor(args.env, config, args.floor_updates) if args.floor_updates > 0 else None

    print(f"\n{args.env}, {args.steps} steps, threads {torch.get_num_threads()}, "
          f"hidden {config.network.hidden}, batch {config.batch_size}, lr {config.actor_lr}")
    summarise(rows, floor)
    if args.json:
        figures = {"runs": rows, **({"floor_updates_per_s": floor} if floor else {})}
        args.json.write_text(json.dumps(figures, indent=2))
    if args.plot:
        plot(rows, floor, args.plot, f"{args.env}, {args.steps} steps: {' vs '.join(name for name, *_ in runs)}")


if __name__ == "__main__":
    main()
