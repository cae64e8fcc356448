"""What the demo prints at the end: the learning curve, the bag, and each loop's share: its
steps, deadline misses and actor version, what was recorded of it and learned from."""

from __future__ import annotations

import csv
import json
import re
from dataclasses import dataclass
from pathlib import Path

import yaml

from ddpg_ros.run_files import BEST_FILE, CURVE_CSV, CURVE_PNG, FINAL_CLIP, POLICY_FILE, TRAINING_FILE, VIDEOS_DIR


def print_curve(csv_path: Path) -> list[dict]:
    if not csv_path.exists():
        return []
    with csv_path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    if rows:
        print("\nlearning curve (noise-free evaluation of the exported actor):", flush=True)
        print(f"{'env steps':>10} {'episodes':>9} {'eval return':>12} {'+-':>8} {'exploring':>10} {'wall s':>7}")
        for r in rows:
            print(f"{int(float(r['step'])):>10d} {int(float(r['episodes'])):>9d} {float(r['eval_return_mean']):>12.1f} "
                  f"{float(r['eval_return_std']):>8.1f} {float(r['train_return_recent']):>10.1f} "
                  f"{float(r['wall_s']):>7.0f}")
    return rows


def print_bag(bag: Path, elapsed_s: float) -> None:
    files = sorted(bag.glob("*.mcap"))
    size = sum(f.stat().st_size for f in files)
    meta = yaml.safe_load((bag / "metadata.yaml").read_text()) if (bag / "metadata.yaml").exists() else {}
    count = meta.get("rosbag2_bagfile_information", {}).get("message_count", "?")
    print(f"\n[demo] {elapsed_s:.0f} s; bags: {bag} ({len(files)} .mcap files, {size / 1e6:.1f} MB, "
          f"{count} messages)", flush=True)


@dataclass(frozen=True)
class LoopFiles:
    """One control loop of the run: its namespace, seed, and the folder of its nodes' stats files."""

    namespace: str
    seed: int
    logs: Path

    @property
    def sim_stats(self) -> Path:
        return self.logs / "sim.json"

    @property
    def policy_stats(self) -> Path:
        return self.logs / "policy.json"

    @property
    def actor_state(self) -> Path:
        """policy_node's actor_state: the newest version it took of the run's key."""
        return self.logs / "actor_state.json"


def trainer_transitions(trainer_log: Path) -> dict[str, int]:
    """The transitions the trainer learned from per loop, from its closing 'trainer: loop NS: N
    transitions' lines (ddpg_ros.bags.loop_summaries)."""
    text = trainer_log.read_text() if trainer_log.exists() else ""
    return {ns: int(n) for ns, n in re.findall(r"^trainer: loop (\S+): (\d+) transitions", text, re.MULTILINE)}


def print_loop(loop: LoopFiles, recorded: dict[str, int], learned: dict[str, int]) -> None:
    """One line: the loop's steps, misses and last actor version (its nodes' stats files), how many
    of the observations its sim published the recorder has, and how many transitions were learned."""
    try:
        sim = json.loads(loop.sim_stats.read_text())
        policy = json.loads(loop.policy_stats.read_text())
        published, steps = sim["steps"] + sim["episodes"], sim["steps"]
        line = (f"{steps} steps ({sim['achieved_rate_hz']:.0f} steps/s), {sim['deadline_misses']} deadline misses, "
                f"actor version {policy['policy_version']} ({policy.get('actors_taken', 0)} taken, "
                f"{policy.get('actors_refused', 0)} refused)")
    except (OSError, KeyError, TypeError, ValueError) as exc:
        print(f"[demo] loop {loop.namespace}: no statistics ({exc})", flush=True)
        return
    observations = recorded.get(f"{loop.namespace.rstrip('/')}/observation", 0)
    line += f"; the sim published {published} observations and the recorder has {observations} of them"
    if observations < published:
        line += " (the nodes stop together: one in flight at the stop can miss it)"
    if loop.namespace in learned:
        line += f"; the trainer learned from {learned[loop.namespace]} transitions"
    print(f"[demo] loop {loop.namespace}: {line}", flush=True)


def recorded_counts(recorder_stats: Path) -> dict[str, int]:
    try:
        return dict(json.loads(recorder_stats.read_text())["messages"])
    except (OSError, KeyError, TypeError, ValueError):
        return {}


def report(run: Path, loops: list[LoopFiles], elapsed_s: float) -> None:
    trainer = run / "trainer"
    rows = print_curve(trainer / CURVE_CSV)
    print_bag(run / "bags" / "loop", elapsed_s)
    recorded, learned = recorded_counts(run / "logs" / "recorder.json"), trainer_transitions(run / "logs" / "trainer.log")
    for loop in loops:
        print_loop(loop, recorded, learned)
    clip = trainer / VIDEOS_DIR / FINAL_CLIP
    print(f"[demo] final actor {trainer / POLICY_FILE}, best actor {trainer / BEST_FILE}, "
          f"training checkpoint {trainer / TRAINING_FILE}, curve {trainer / CURVE_PNG}"
          + (f", clip {clip}" if clip.exists() else ""), flush=True)
    if rows:
        first, best = float(rows[0]["eval_return_mean"]), max(float(r["eval_return_mean"]) for r in rows)
        print(f"[demo] noise-free return: first evaluation {first:.1f}, best {best:.1f}, "
              f"last {float(rows[-1]['eval_return_mean']):.1f}", flush=True)
