"""What the demo prints at the end: the learning curve, the bag, and what was recorded of it."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import yaml

from ddpg_ros.run_files import BEST_FILE, CURVE_CSV, CURVE_PNG, POLICY_FILE, TRAINING_FILE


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


def print_recorded(logs: Path, namespace: str) -> None:
    """How many of the observations the sim published the recorder has (from their stats files)."""
    try:
        sim = json.loads((logs / "sim.json").read_text())
        rec = json.loads((logs / "recorder.json").read_text())
        published = sim["steps"] + sim["episodes"]
        recorded = rec["messages"].get(f"{namespace.rstrip('/')}/observation", 0)
    except (OSError, KeyError, TypeError, ValueError):
        return
    print(f"[demo] the sim published {published} observations in {sim['steps']} steps "
          f"({sim['achieved_rate_hz']:.0f} steps/s); the recorder has {recorded} of them"
          + ("" if recorded >= published else " (the nodes stop together: one in flight at the stop can miss it)"),
          flush=True)


def report(run: Path, namespace: str, elapsed_s: float) -> None:
    trainer = run / "trainer"
    rows = print_curve(trainer / CURVE_CSV)
    print_bag(run / "bags" / "loop", elapsed_s)
    print_recorded(run / "logs", namespace)
    print(f"[demo] final actor {trainer / POLICY_FILE}, best actor {trainer / BEST_FILE}, "
          f"training checkpoint {trainer / TRAINING_FILE}, curve {trainer / CURVE_PNG}", flush=True)
    if rows:
        first, best = float(rows[0]["eval_return_mean"]), max(float(r["eval_return_mean"]) for r in rows)
        print(f"[demo] noise-free return: first evaluation {first:.1f}, best {best:.1f}, "
              f"last {float(rows[-1]['eval_return_mean']):.1f}", flush=True)
