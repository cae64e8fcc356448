"""Offline learning from recorded data, recorded through the real loop: DDPG, DDPG+BC, TD3+BC.

    .venv/bin/python benchmarks/offline.py [--behaviour ACTOR] [--replay-bag BAG] [--target 1375]
        [--transitions 100000] [--updates 100000] [--seeds 0 1 2] [--out docs/benchmarks/offline]
        [--work runs/offline]

As in D4RL, one learning run gives both datasets:
  medium-replay  the whole recording of a learning run through the real loop (`python -m demo`:
                 sim_node realtime at --rate, an exploring policy_node that hot-reloads what
                 trainer bags --watch exports, the recorder), run until its noise-free
                 evaluation reaches --target (default a third of the README's 100k return);
  medium         that run's final actor (or --behaviour ACTOR) recorded as a fixed behaviour
                 policy: sim_node (lockstep) + policy_node (Gaussian exploration 0.1) + the
                 recorder, --transitions steps.
(--replay-bag BAG takes a learning run's bag recorded before.) From each, `trainer bags` trains
each variant for each seed and evaluates it noise-free:
  ddpg     the default;
  ddpg+bc  --bc-alpha 2.5 --normalize-observations;
  td3+bc   --algo td3 --bc-alpha 2.5 --normalize-observations (Fujimoto & Gu 2021).
Printed as a table with the behaviour's return (medium: the actor's, noise-free; medium-replay:
the recorded episodes' mean, many policies) and the D4RL-normalised score
100 (R + 280.18) / (12135.0 + 280.18) (D4RL's HalfCheetah random and expert returns); written as
JSON and a PNG into --out (the bags and the training runs go to --work). For comparison, on
another dataset (D4RL halfcheetah-medium-v2): TD3+BC 48.3, IQL 47.4 (as published).
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from ddpg_ros.run_files import POLICY_FILE
from loop_processes import ros_env, run_until_sim_exits, start_node

ROOT = Path(__file__).resolve().parents[1]
VARIANTS = {
    "ddpg": [],
    "ddpg+bc": ["--bc-alpha", "2.5", "--normalize-observations"],
    "td3+bc": ["--algo", "td3", "--bc-alpha", "2.5", "--normalize-observations"],
}
D4RL_RANDOM, D4RL_EXPERT = -280.18, 12135.0


def d4rl_score(ret: float) -> float:
    return 100.0 * (ret - D4RL_RANDOM) / (D4RL_EXPERT - D4RL_RANDOM)


def record_medium(work: Path, behaviour: Path, env_id: str, transitions: int, domain: int) -> tuple[Path, dict]:
    """The behaviour actor's bag through sim_node + policy_node + recorder, and the sim's statistics."""
    env, bag = ros_env(domain), work / "medium"
    recorder = start_node("recorder", {"output": str(bag)}, env, work / "recorder.log")
    policy = start_node("policy_node", {"checkpoint": str(behaviour), "exploration": "gaussian",
                                        "exploration_sigma": 0.1, "seed": 1}, env, work / "policy.log")
    sim = start_node("sim_node", {"env_id": env_id, "mode": "lockstep", "action_timeout": 1.0,
                                  "max_steps": transitions, "wait_for_recorder": True,
                                  "stats_file": str(work / "sim.json")}, env, work / "sim.log")
    run_until_sim_exits(sim, [policy, recorder], transitions / 100 + 300, work / "sim.log")
    return bag, json.loads((work / "sim.json").read_text())


def record_learning_run(work: Path, args) -> tuple[Path, Path, list[float]]:
    """'medium-replay': the demo's bag, its final actor and the returns of its recorded episodes."""
    cmd = [sys.executable, "-m", "demo", "--env", args.env, "--rate", str(args.rate), "--target-return",
           str(args.target), "--eval-every", "5000", "--time-limit", str(args.learn_time_limit),
           "--out", str(work / "learning"), "--namespace", "/offline"]
    print(f"medium-replay: learning through the real loop until the evaluation reaches {args.target:g} "
          f"(log: {work / 'learning.log'})", flush=True)
    with open(work / "learning.log", "w") as log:
        done = subprocess.run(cmd, env=ros_env(args.domain), cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    if done.returncode != 0:
        raise SystemExit(f"the learning run failed (exit {done.returncode}): see {work / 'learning.log'}")
    run = sorted((work / "learning").glob("demo-*"))[-1]
    returns = json.loads((run / "logs" / "sim.json").read_text())["episode_returns"]
    return run / "bags" / "loop", run / "trainer" / POLICY_FILE, returns


def noise_free_return(actor: Path, env_id: str, episodes: int = 10) -> float:
    out = subprocess.run([sys.executable, "-m", "trainer", "eval", str(actor), "--env", env_id,
                          "--episodes", str(episodes)], capture_output=True, text=True, check=True, cwd=ROOT)
    return float(re.search(r"return (-?[\d.]+)", out.stdout).group(1))


def train(bag: Path, env_id: str, variant: str, seed: int, updates: int, out: Path) -> dict:
    cmd = [sys.executable, "-m", "trainer", "bags", str(bag), "--env", env_id, "--updates", str(updates),
           "--eval-every", str(updates), "--eval-episodes", "10", "--seed", str(seed), "--no-progress",
           "--out", str(out), "--overwrite", *VARIANTS[variant]]
    start = time.monotonic()
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{done.stdout[-1500:]}{done.stderr[-1500:]}")
    found = re.search(r"final noise-free return (-?[\d.]+) \+- ([\d.]+)", done.stdout)
    transitions = re.search(r"on (\d+) transitions", done.stdout)
    return {"variant": variant, "seed": seed, "return": float(found.group(1)), "std": float(found.group(2)),
            "transitions": int(transitions.group(1)), "wall_s": round(time.monotonic() - start, 1)}


def summarise(runs: list[dict], behaviour: float) -> dict:
    table = {}
    for variant in VARIANTS:
        returns = [r["return"] for r in runs if r["variant"] == variant]
        table[variant] = {"return_mean": float(np.mean(returns)), "return_std": float(np.std(returns)),
                          "d4rl_score": d4rl_score(float(np.mean(returns))), "seeds": len(returns)}
    table["behaviour"] = {"return_mean": behaviour, "d4rl_score": d4rl_score(behaviour)}
    return table


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    datasets = list(results)
    fig, axes = plt.subplots(1, len(datasets), figsize=(5 * len(datasets), 4), squeeze=False)
    for ax, name in zip(axes[0], datasets):
        table = results[name]["table"]
        ax.bar(list(VARIANTS), [table[v]["return_mean"] for v in VARIANTS],
               yerr=[table[v]["return_std"] for v in VARIANTS], capsize=4, color="tab:blue")
        ax.axhline(table["behaviour"]["return_mean"], color="tab:orange", linestyle="--", label="behaviour policy")
        ax.set_title(f"{name}: noise-free return"), ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def markdown(results: dict) -> str:
    lines = ["| dataset | transitions | behaviour | ddpg | ddpg+bc | td3+bc |", "| --- | --- | --- | --- | --- | --- |"]
    for name, result in results.items():
        t = result["table"]
        cells = [f"{t[v]['return_mean']:.0f} ± {t[v]['return_std']:.0f} ({t[v]['d4rl_score']:.1f})" for v in VARIANTS]
        lines.append(f"| {name} | {result['transitions']} | {t['behaviour']['return_mean']:.0f} "
                     f"({t['behaviour']['d4rl_score']:.1f}) | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def run_dataset(name: str, bag: Path, behaviour: float, transitions: int, args) -> dict:
    runs = []
    for variant in VARIANTS:
        for seed in args.seeds:
            runs.append(train(bag, args.env, variant, seed, args.updates, args.work / "runs" / name / f"{variant}-{seed}"))
            print(f"{name} {variant} seed {seed}: return {runs[-1]['return']:.1f} ({runs[-1]['wall_s']} s)", flush=True)
    transitions = transitions if transitions >= 0 else runs[0]["transitions"]
    return {"bag": str(bag), "transitions": transitions, "runs": runs, "table": summarise(runs, behaviour)}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--behaviour", type=Path, help="the fixed actor that records 'medium' "
                        "(default: the learning run's final actor)")
    parser.add_argument("--replay-bag", type=Path, help="a learning run's bag recorded before, for 'medium-replay'")
    parser.add_argument("--datasets", nargs="+", choices=("medium", "medium-replay"), default=["medium", "medium-replay"])
    parser.add_argument("--env", default="HalfCheetah-v5")
    parser.add_argument("--target", type=float, default=4123.7 / 3, help="the learning run stops at this "
                        "evaluation return (default: a third of the README's HalfCheetah 100k return)")
    parser.add_argument("--rate", type=float, default=100.0, help="the learning run's loop rate, steps/s")
    parser.add_argument("--learn-time-limit", type=float, default=3600.0, help="seconds the learning run may take")
    parser.add_argument("--transitions", type=int, default=100_000, help="'medium': steps recorded")
    parser.add_argument("--updates", type=int, default=100_000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--domain", type=int, default=77)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "benchmarks" / "offline", help="JSON and PNG")
    parser.add_argument("--work", type=Path, default=ROOT / "runs" / "offline", help="the bags, logs and runs")
    return parser


def main() -> int:
    args = build_parser().parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    args.work.mkdir(parents=True, exist_ok=True)
    replay_bag, behaviour, replay_returns = args.replay_bag, args.behaviour, []
    if behaviour is None or ("medium-replay" in args.datasets and replay_bag is None):
        replay_bag, learned, replay_returns = record_learning_run(args.work, args)
        behaviour = behaviour or learned
    results, config = {}, {"env": args.env, "updates": args.updates, "seeds": args.seeds,
                           "behaviour": str(behaviour), "target": args.target}
    if "medium" in args.datasets:
        bag, sim_stats = record_medium(args.work, behaviour.resolve(), args.env, args.transitions, args.domain)
        behaviour_return = noise_free_return(behaviour.resolve(), args.env)
        data_return = float(np.mean(sim_stats["episode_returns"] or [np.nan]))
        print(f"medium: {sim_stats['steps']} steps recorded in {bag}; behaviour policy noise-free return "
              f"{behaviour_return:.1f}, with its exploration {data_return:.1f}", flush=True)
        config["behaviour_return_with_exploration"] = data_return
        results["medium"] = run_dataset("medium", bag, behaviour_return, sim_stats["steps"], args)
    if "medium-replay" in args.datasets:
        replay_return = float(np.mean(replay_returns)) if replay_returns else float("nan")
        results["medium-replay"] = run_dataset("medium-replay", replay_bag, replay_return, -1, args)
    (args.out / "offline.json").write_text(json.dumps({"config": config, "results": results}, indent=2))
    plot(results, args.out / "offline.png")
    print(markdown(results))
    print(f"wrote {args.out / 'offline.json'} and {args.out / 'offline.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
