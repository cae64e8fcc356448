"""How much delay and sensor noise a trained actor survives, nominal- against robust-trained.

For each env: three `trainer gym` runs side by side with the same seed and steps: nominal,
robust (--obs-noise, --action-delay-ms: a delay drawn per episode), and robust with the last
action in the observation (--last-action-in-observation: the command still in effect during a
delay is then part of what the actor sees); then `trainer robustness` on each run's best actor
over the same grid. Written to
docs/benchmarks/robustness-<env>.json and .png, with the headline figures: the return at
nominal, at one control period of delay and at noise 0.1 and 0.3, and the largest delay and
noise at which an actor keeps 90 % of its return above a random policy's (returns can be
negative, as Pendulum's are, so "90 % of the return" is measured from the random policy up).

    python benchmarks/robustness.py --envs Pendulum-v1 HalfCheetah-v5
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from ddpg_ros.envs import make_env
from trainer.evaluation import random_policy_return

ROOT = Path(__file__).resolve().parents[1]
TRAINER = [sys.executable, "-m", "trainer.cli"]
KEEP = 0.9

# Per env: training steps, the robust runs' training perturbation, the grid. Delays: HalfCheetah
# steps its 5 substeps of 10 ms, so 10 ms is the resolution; Pendulum has no substeps (whole
# steps of 50 ms). The robust runs train with noise 0.1 of the observations' std and a delay up
# to one control period (50 ms). Twice that (noise 0.2, delays up to 100 ms) did not learn
# within the nominal budget: Pendulum -633 against the nominal -134 at 20k steps, HalfCheetah
# -411 against 1307 at 55k.
SETUPS = {
    "Pendulum-v1": {"steps": 20_000, "train": ["--obs-noise", "0.1", "--action-delay-ms", "50"],
                    "delays": [0, 50, 100, 150, 200], "noises": [0, 0.1, 0.2, 0.3, 0.5]},
    "HalfCheetah-v5": {"steps": 100_000, "train": ["--obs-noise", "0.1", "--action-delay-ms", "50"],
                       "delays": [0, 10, 20, 30, 50, 75, 100, 150], "noises": [0, 0.1, 0.2, 0.3, 0.5]},
}


def finished(run: Path, steps: int) -> bool:
    summary = run / "summary.json"
    return summary.exists() and json.loads(summary.read_text()).get("steps") == steps


def train_all(env_id: str, setup: dict, out: Path, seed: int, threads: int, keep: bool) -> dict[str, Path]:
    """The three runs at once (one torch thread each; with `keep`, not those already finished);
    their folders."""
    options = {"nominal": [], "robust": setup["train"],
               "robust+last action": [*setup["train"], "--last-action-in-observation"]}
    runs = {name: out / name.replace(" ", "_").replace("+", "_") for name in options}
    procs = []
    for name, run in runs.items():
        if keep and finished(run, setup["steps"]):
            print(f"{name}: kept {run}", flush=True)
            continue
        extra = options[name]
        cmd = [*TRAINER, "gym", "--env", env_id, "--steps", str(setup["steps"]), "--seed", str(seed),
               "--threads", str(threads), "--out", str(run), "--overwrite", "--no-progress", *extra]
        print(" ".join(cmd[2:]), flush=True)
        procs.append((name, subprocess.Popen(cmd, cwd=ROOT, stdout=open(run.with_suffix(".log"), "w"), stderr=subprocess.STDOUT)))
    for name, p in procs:
        if p.wait() != 0:
            sys.exit(f"{name} training failed: see {runs[name].with_suffix('.log')}")
    return runs


def grids(runs: dict[str, Path], setup: dict, episodes: int) -> dict[str, dict]:
    """`trainer robustness` on each run's best actor, all at once; their results."""
    procs = {}
    for name, run in runs.items():
        cmd = [*TRAINER, "robustness", str(run / "best_actor.safetensors"), "--obs-noise", *map(str, setup["noises"]),
               "--action-delay-ms", *map(str, setup["delays"]), "--episodes", str(episodes),
               "--json", str(run / "robustness.json"), "--plot", str(run / "robustness.png"), "--no-progress"]
        print(" ".join(cmd[2:]), flush=True)
        procs[name] = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL)
    for name, proc in procs.items():
        if proc.wait() != 0:
            sys.exit(f"trainer robustness failed on {runs[name]}")
    return {name: json.loads((run / "robustness.json").read_text()) for name, run in runs.items()}


def at(result: dict, noise: float, delay: float) -> float:
    return next(c["return_mean"] for c in result["cells"] if c["obs_noise"] == noise and c["action_delay_ms"] == delay)


def largest_kept(result: dict, random: float, axis: str) -> float:
    """The largest delay (at noise 0) or noise (at delay 0) up to which every grid point keeps
    KEEP of the nominal return above `random`."""
    nominal = result["nominal"]["return_mean"]
    other = "obs_noise" if axis == "action_delay_ms" else "action_delay_ms"
    kept = 0.0
    for cell in sorted((c for c in result["cells"] if c[other] == 0), key=lambda c: c[axis]):
        if (cell["return_mean"] - random) < KEEP * (nominal - random):
            break
        kept = cell[axis]
    return kept


def headline(result: dict, random: float, period_ms: float) -> dict:
    return {"nominal": result["nominal"]["return_mean"], f"delay {period_ms:g} ms": at(result, 0, period_ms),
            "noise 0.1": at(result, 0.1, 0), "noise 0.3": at(result, 0.3, 0),
            "keeps 90 % up to delay ms": largest_kept(result, random, "action_delay_ms"),
            "keeps 90 % up to noise": largest_kept(result, random, "obs_noise")}


def plot(env_id: str, results: dict, random: float, png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (by_delay, by_noise) = plt.subplots(1, 2, figsize=(11, 4), dpi=110)
    for name, result in results.items():
        cells = [c for c in result["cells"] if c["obs_noise"] == 0]
        by_delay.plot([c["action_delay_ms"] for c in cells], [c["return_mean"] for c in cells], marker="o", label=name)
        cells = [c for c in result["cells"] if c["action_delay_ms"] == 0]
        by_noise.plot([c["obs_noise"] for c in cells], [c["return_mean"] for c in cells], marker="o", label=name)
    for ax, xlabel in ((by_delay, "action delay (ms), no noise"), (by_noise, "observation noise (x nominal std), no delay")):
        ax.axhline(random, color="grey", linewidth=0.8, linestyle=":", label="random policy")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("noise-free return (mean)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small")
    fig.suptitle(f"{env_id}: nominal- and robust-trained actors under delay and noise")
    fig.tight_layout()
    fig.savefig(png)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", nargs="+", default=list(SETUPS), choices=list(SETUPS))
    parser.add_argument("--steps", type=int, help="training steps (default: the env's, in SETUPS)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=10, help="episodes per grid cell")
    parser.add_argument("--threads", type=int, default=1, help="torch threads per training run")
    parser.add_argument("--out", type=Path, default=Path("runs/robustness"))
    parser.add_argument("--docs", type=Path, default=ROOT / "docs" / "benchmarks")
    parser.add_argument("--keep-finished", action="store_true",
                        help="do not retrain a run whose folder already holds its finished summary")
    args = parser.parse_args()
    for env_id in args.envs:
        setup, out = {**SETUPS[env_id], **({"steps": args.steps} if args.steps else {})}, args.out / env_id
        out.mkdir(parents=True, exist_ok=True)
        runs = train_all(env_id, setup, out, args.seed, args.threads, args.keep_finished)
        results = grids(runs, setup, args.episodes)
        random = random_policy_return(env_id, args.episodes)
        period_ms = float(make_env(env_id).unwrapped.dt) * 1e3
        summary = {name: headline(r, random, period_ms) for name, r in results.items()}
        record = {"env": env_id, "seed": args.seed, "steps": setup["steps"], "robust_training": setup["train"],
                  "random_policy_return": random, "headline": summary, "grids": results,
                  "command": f"python benchmarks/robustness.py --envs {env_id} --seed {args.seed} "
                             f"--episodes {args.episodes} --steps {setup['steps']}"}
        stem = args.docs / f"robustness-{env_id.split('-')[0].lower()}"
        stem.with_suffix(".json").write_text(json.dumps(record, indent=2) + "\n")
        plot(env_id, results, random, stem.with_suffix(".png"))
        print(f"\n{env_id} (random policy {random:.1f}):")
        for name, figures in summary.items():
            print(f"  {name:>18}: " + ", ".join(f"{k} {v:.1f}" for k, v in figures.items()))
        print(f"wrote {stem}.json and .png", flush=True)


if __name__ == "__main__":
    main()
