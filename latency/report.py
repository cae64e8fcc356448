"""What the latency tool prints and writes: summaries, the table, the histogram, the budget."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ddpg_ros.ros.stats import SUMMARY_KEYS, summarize

COLUMNS = ("p50_ms", "p90_ms", "p99_ms", "p999_ms", "max_ms", "misses")


def summary_ms(samples_s: np.ndarray, misses: int, count: int | None = None) -> dict:
    """count, misses and p50_ms ... mean_ms of round trips given in seconds (NaN when there are none)."""
    summary = summarize(samples_s, scale=1e3)
    out = {"count": int(summary["count"] if count is None else count), "misses": int(misses)}
    out.update({f"{k}_ms": summary.get(k, float("nan")) for k in SUMMARY_KEYS})
    return out


def ratios(loop: dict, floor: dict) -> dict:
    return {k: (loop[k] / floor[k] if floor.get(k) and floor[k] > 0 else float("nan"))
            for k in COLUMNS if k != "misses"}


def table(result: dict) -> str:
    loop, floor, ratio = result["loop"], result["floor"], result["ratio"]
    head = f"{'':14s}" + "".join(f"{h:>9s}" for h in ("p50", "p90", "p99", "p99.9", "max", "misses"))
    rows = [head]
    for name, d in (("loop (ms)", loop), ("floor (ms)", floor)):
        rows.append(f"{name:14s}" + "".join(f"{d[k]:9.3f}" for k in COLUMNS[:-1]) + f"{d['misses']:9d}")
    rows.append(f"{'loop / floor':14s}" + "".join(f"{ratio[k]:8.2f}x" for k in COLUMNS[:-1]))
    return "\n".join(rows)


def tick_profile(result: dict) -> dict:
    """Where the loop's microseconds go, p50 and p99 of each part (NaN where a part was not
    measured): the sim's own work on a tick, policy_node's answer and its actor call, and the
    round trip beside the floor's; `transport` is the loop's p50 round trip less policy_node's
    p50 compute (the middleware both ways and the wake-ups; percentiles do not subtract, so
    p50 only)."""
    def part(summary: dict | None, scale: float = 1.0) -> dict:
        summary = summary or {}
        return {q: summary.get(q, float("nan")) * scale for q in ("p50", "p99")}
    loop, floor = ({"p50": d["p50_ms"] * 1e3, "p99": d["p99_ms"] * 1e3} for d in (result["loop"], result["floor"]))
    parts = {"sim tick lateness": part(result.get("tick_lateness_ms"), 1e3),
             "sim physics": part(result.get("sim_physics_us")),
             "sim compose + publish": part(result.get("sim_publish_us")),
             "policy compute": part(result.get("policy_compute_us")),
             "  of which the actor": part(result.get("policy_inference_us")),
             "round trip": loop, "floor round trip": floor}
    parts["transport (round trip - compute)"] = {"p50": loop["p50"] - parts["policy compute"]["p50"],
                                                 "p99": float("nan")}
    return parts


def profile_table(profile: dict) -> str:
    rows = [f"{'tick profile (us)':34s}{'p50':>9s}{'p99':>9s}"]
    rows += [f"{name:34s}{d['p50']:9.1f}{d['p99']:9.1f}".replace("nan", "  -") for name, d in profile.items()]
    return "\n".join(rows)


def load_average() -> list[float]:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return []


def histogram(path: Path, loop: np.ndarray, floor: np.ndarray, result: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    both = np.concatenate([loop, floor]) * 1e3
    both = both[both > 0]
    if len(both) == 0:
        return
    bins = np.logspace(np.log10(both.min() * 0.9), np.log10(both.max() * 1.1), 80)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for name, data, colour in (("loop", loop, "tab:blue"), ("floor", floor, "tab:gray")):
        if len(data):
            ax.hist(data * 1e3, bins=bins, histtype="step", linewidth=1.5, color=colour,
                    label=f"{name}: p50 {result[name]['p50_ms']:.2f}, p99 {result[name]['p99_ms']:.2f} ms")
            ax.axvline(result[name]["p99_ms"], color=colour, linestyle="--", linewidth=1)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("round trip (ms), observation published -> action received at the sim")
    ax.set_ylabel("count")
    cfg = result["config"]
    ax.set_title(f"{cfg['env']} at {cfg['rate_hz']:g} Hz, {cfg['steps']} steps"
                 f"{' + recorder' if cfg['record'] else ''}; load avg {result['load_average_start'][:1]}")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def check_budget(result: dict, args) -> list[str]:
    loop, floor = result["loop"], result["floor"]
    failures = []
    if args.max_p99_ratio is not None:
        limit = args.max_p99_ratio * floor["p99_ms"]
        if not loop["p99_ms"] <= limit:
            failures.append(f"loop p99 {loop['p99_ms']:.3f} ms > {args.max_p99_ratio:g} x floor p99 "
                            f"{floor['p99_ms']:.3f} ms = {limit:.3f} ms")
    if args.max_p99_ms is not None and not loop["p99_ms"] <= args.max_p99_ms:
        failures.append(f"loop p99 {loop['p99_ms']:.3f} ms > ceiling {args.max_p99_ms:g} ms")
    if args.max_misses is not None and loop["misses"] > args.max_misses:
        failures.append(f"loop misses {loop['misses']} > {args.max_misses}")
    if args.min_rate is not None and not (result["achieved_rate_hz"] or 0.0) >= args.min_rate * args.rate:
        failures.append(f"achieved {result['achieved_rate_hz'] or 0.0:.2f} Hz < {args.min_rate:g} x {args.rate:g} Hz")
    return failures
