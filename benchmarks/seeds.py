"""How a preset learns over seeds: the distribution of final and best-kept returns, beside SB3's DDPG.

    .venv/bin/python benchmarks/seeds.py --env examples/cart_pole/task.yaml --seeds 0-9 --steps 20000 \
        --target 450 --json runs/seeds/cart_pole.json --plot runs/seeds/cart_pole.png
    .venv/bin/python benchmarks/seeds.py --env HalfCheetah-v5 --seeds 5-9 --steps 100000 --eval-every 10000
    .venv/bin/python benchmarks/seeds.py --env Pendulum-v1 --seeds 0-4 --no-sb3 -- --noise param

Ours is each seed's `trainer gym --env ENV --steps N --seed S` run as a user runs it (anything
after `--` goes to it too: an ablation is a flag); its curve is the run's learning_curve.csv.
SB3's DDPG trains on the same env and seeds with the preset's settings (benchmarks/compare_sb3.py)
and is evaluated at the same steps on the same evaluation seeds (trainer.evaluation). Of each
seed: the final return (the last noise-free evaluation) and the best kept (the best evaluation,
which `trainer gym` keeps as best_actor.safetensors). Of each implementation over the seeds: mean,
median, worst, and the share at or above --target; and, for scale, a uniformly random policy's
return on the same env (trainer.evaluation.random_policy_return). --jobs runs that many seeds at once (one
torch thread each); steps/s are then shared cores' figures, comparable only within one run.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import statistics
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ddpg_ros.run_files import CURVE_CSV, SUMMARY_JSON  # noqa: E402


def seed_list(text: str) -> list[int]:
    """'0-9' or '5,7,9' (or one seed)."""
    if "-" in text:
        low, high = (int(part) for part in text.split("-", 1))
        return list(range(low, high + 1))
    return [int(part) for part in text.split(",")]


def ours_command(args, seed: int, out: Path) -> list[str]:
    return [sys.executable, "-m", "trainer.cli", "gym", "--env", args.env, "--steps", str(args.steps),
            "--seed", str(seed), "--eval-every", str(args.eval_every), "--eval-episodes", str(args.eval_episodes),
            "--preset", args.preset, "--threads", "1", "--no-progress", "--out", str(out), *args.trainer_args]


def sb3_command(args, seed: int, out: Path) -> list[str]:
    return [sys.executable, __file__, "--sb3-worker", str(out / "sb3.json"), "--env", args.env,
            "--steps", str(args.steps), "--seeds", str(seed), "--eval-every", str(args.eval_every),
            "--eval-episodes", str(args.eval_episodes), "--preset", args.preset]


def ours_result(out: Path) -> dict:
    with (out / CURVE_CSV).open(newline="") as f:
        curve = [(int(float(row["step"])), float(row["eval_return_mean"])) for row in csv.DictReader(f)]
    summary = json.loads((out / SUMMARY_JSON).read_text())
    return {"curve": curve, "steps_per_s": summary.get("steps_per_s")}


def run_all(args, runs: Path) -> list[dict]:
    """Every (implementation, seed) run, --jobs at a time; each its curve and steps/s."""
    queue = [(impl, seed) for seed in args.seeds for impl in (["ours", "sb3"] if args.sb3 else ["ours"])]
    running: list[tuple[str, int, Path, subprocess.Popen]] = []
    results = []
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    while queue or running:
        while queue and len(running) < args.jobs:
            impl, seed = queue.pop(0)
            out = runs / f"{impl}-seed{seed}"
            out.mkdir(parents=True, exist_ok=True)
            command = ours_command(args, seed, out) if impl == "ours" else sb3_command(args, seed, out)
            log = (out / "run.log").open("w")
            running.append((impl, seed, out, subprocess.Popen(command, cwd=ROOT, env=env, stdout=log,
                                                              stderr=subprocess.STDOUT)))
            print(f"[seeds] {impl} seed {seed}: started ({out})", flush=True)
        time.sleep(1.0)
        for entry in [e for e in running if e[3].poll() is not None]:
            running.remove(entry)
            results.append(finished(*entry))
    return sorted(results, key=lambda r: (r["impl"], r["seed"]))


def finished(impl: str, seed: int, out: Path, proc: subprocess.Popen) -> dict:
    if proc.returncode != 0:
        raise SystemExit(f"[seeds] {impl} seed {seed} failed (exit {proc.returncode}); see {out / 'run.log'}")
    result = ours_result(out) if impl == "ours" else json.loads((out / "sb3.json").read_text())
    returns = [r for _, r in result["curve"]]
    row = {"impl": impl, "seed": seed, "final": returns[-1], "best": max(returns), **result}
    print(f"[seeds] {impl} seed {seed}: final {row['final']:.1f}, best {row['best']:.1f}", flush=True)
    return row


def distribution(values: list[float], target: float | None) -> dict:
    figures = {"mean": statistics.fmean(values), "median": statistics.median(values), "worst": min(values),
               "n": len(values)}
    if target is not None:
        figures["at_target"] = sum(v >= target for v in values)
    return figures


def summarise(rows: list[dict], target: float | None) -> dict:
    """Per implementation: the distributions of final and best-kept returns, and mean steps/s."""
    summary = {}
    for impl in dict.fromkeys(r["impl"] for r in rows):
        mine = [r for r in rows if r["impl"] == impl]
        speeds = [r["steps_per_s"] for r in mine if r.get("steps_per_s")]
        summary[impl] = {"final": distribution([r["final"] for r in mine], target),
                         "best": distribution([r["best"] for r in mine], target),
                         "steps_per_s": statistics.fmean(speeds) if speeds else None}
    return summary


def print_tables(rows: list[dict], summary: dict, target: float | None) -> None:
    seeds = sorted({r["seed"] for r in rows})
    by = {(r["impl"], r["seed"]): r for r in rows}
    print("\n| impl | " + " | ".join(f"seed {s}" for s in seeds) + " |")
    print("| --- |" + " --- |" * len(seeds))
    for impl in summary:
        cells = [f"{by[impl, s]['final']:.1f} ({by[impl, s]['best']:.1f})" if (impl, s) in by else "-" for s in seeds]
        print(f"| {impl} final (best) | " + " | ".join(cells) + " |")
    share = f" | at or above {target:g}" if target is not None else ""
    print(f"\n| impl | returns | mean | median | worst{share} | steps/s |")
    print("| --- | --- | --- | --- | ---" + (" | ---" if target is not None else "") + " | --- |")
    for impl, figures in summary.items():
        for kind in ("final", "best"):
            d = figures[kind]
            at = f" | {d['at_target']} of {d['n']}" if target is not None else ""
            speed = f"{figures['steps_per_s']:.0f}" if figures["steps_per_s"] else "-"
            print(f"| {impl} | {kind} | {d['mean']:.1f} | {d['median']:.1f} | {d['worst']:.1f}{at} | {speed} |")


def plot(rows: list[dict], target: float | None, title: str, path: Path) -> None:
    """Every seed's curve, one panel per implementation."""
    import matplotlib
    matplotlib.use("Agg")  # no display
    import matplotlib.pyplot as plt

    impls = list(dict.fromkeys(r["impl"] for r in rows))
    fig, axes = plt.subplots(1, len(impls), figsize=(5.5 * len(impls), 4), sharey=True, squeeze=False)
    for axis, impl in zip(axes[0], impls):
        for r in (r for r in rows if r["impl"] == impl):
            steps, returns = zip(*r["curve"])
            axis.plot(steps, returns, marker=".", label=f"seed {r['seed']}")
        if target is not None:
            axis.axhline(target, color="grey", linestyle="--", label=f"target {target:g}")
        axis.set_title(impl)
        axis.set_xlabel("env steps")
        axis.grid(alpha=0.3)
        axis.legend(fontsize=7)
    axes[0][0].set_ylabel("noise-free return")
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def sb3_worker(args) -> None:
    """One SB3 run (this script run again by run_all): its curve as JSON in args.sb3_worker."""
    import numpy as np
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    from benchmarks.compare_sb3 import sb3_model
    from ddpg_ros.ddpg.config import make_config
    from ddpg_ros.envs import make_env
    from trainer.evaluation import EVAL_SEED_OFFSET, episode_returns

    torch.set_num_threads(1)
    seed, curve, train_s = args.seeds[0], [], [0.0, time.perf_counter()]
    first = seed + EVAL_SEED_OFFSET  # trainer.evaluation's evaluation seeds
    model = sb3_model(args.env, args.steps, seed, make_config(args.preset))
    eval_env = make_env(args.env)

    class Evaluate(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % args.eval_every == 0:
                train_s[0] += time.perf_counter() - train_s[1]
                returns = episode_returns(eval_env, lambda obs: model.predict(obs, deterministic=True)[0],
                                          range(first, first + args.eval_episodes))
                curve.append((self.num_timesteps, float(np.mean(returns))))
                train_s[1] = time.perf_counter()
            return True

    model.learn(total_timesteps=args.steps, callback=Evaluate())
    Path(args.sb3_worker).write_text(json.dumps({"curve": curve, "steps_per_s": args.steps / train_s[0]}))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    parser.add_argument("--env", default="examples/cart_pole/task.yaml", help="a gymnasium id or a task file")
    parser.add_argument("--preset", default="modern")
    parser.add_argument("--seeds", type=seed_list, default=list(range(10)), help="'0-9' or '5,7,9'")
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--eval-every", type=int, default=2000)
    parser.add_argument("--eval-episodes", type=int, default=5)
    parser.add_argument("--target", type=float, help="a return that counts as learnt (the share of seeds at it)")
    parser.add_argument("--sb3", action=argparse.BooleanOptionalAction, default=True, help="also train SB3's DDPG")
    parser.add_argument("--jobs", type=int, default=max(1, (os.cpu_count() or 1)), help="runs at once")
    parser.add_argument("--out", type=Path, default=ROOT / "runs" / "seeds", help="run folders go in here")
    parser.add_argument("--json", type=Path, help="write every figure here")
    parser.add_argument("--plot", type=Path, help="and every seed's curve as a PNG here")
    parser.add_argument("--sb3-worker", metavar="JSON", help=argparse.SUPPRESS)
    parser.add_argument("trainer_args", nargs="*", help="after --: more `trainer gym` options for ours")
    return parser


def main() -> None:
    args = build_parser().parse_args()
    if args.sb3_worker:
        return sb3_worker(args)
    runs = args.out / datetime.now().strftime("%Y%m%d-%H%M%S")
    print(f"[seeds] {args.env}, preset {args.preset}, seeds {args.seeds}, {args.steps} steps: {runs}", flush=True)
    rows = run_all(args, runs)
    summary = summarise(rows, args.target)
    print_tables(rows, summary, args.target)
    from trainer.evaluation import random_policy_return

    summary["random_policy_return"] = random_policy_return(args.env)
    print(f"\na uniformly random policy: {summary['random_policy_return']:.1f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({
            "date": datetime.now().isoformat(timespec="seconds"), "command": " ".join(sys.argv),
            "cpu_count": os.cpu_count(), "env": args.env, "preset": args.preset, "steps": args.steps,
            "target": args.target, "summary": summary, "runs": rows}, indent=1))
    if args.plot:
        extra = f" ({' '.join(args.trainer_args)})" if args.trainer_args else ""
        plot(rows, args.target, f"{args.env}, preset {args.preset}{extra}, {args.steps} steps, "
             f"{len(args.seeds)} seeds", args.plot)


if __name__ == "__main__":
    main()
