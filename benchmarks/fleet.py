"""The fleet (issue 23) at 1, 2, 4 robots: what the learner gets, how fast it learns, how fast actors arrive.

    .venv/bin/python benchmarks/fleet.py --robots 1 2 4 --env Pendulum-v1 [--time-limit 150]
    .venv/bin/python benchmarks/fleet.py --robots 1 2 4 --env HalfCheetah-v5 --rate 100 --json runs/hc.json

Each N is one run of `python -m demo --robots N` (N sim_node + policy_node pairs in
/robot1../robotN, one recorder, one `trainer bags --watch --publish-actor`), on a ROS domain of
its own, with an observer node of this script's (benchmarks/fleet_observer.py) beside it. Of
each run:
  data rate    transitions/s into the learner: the slope of `transitions` over `wall_s` in the
               trainer's train_stats.csv (first row to last: the loop is running by then);
  updates/s    the slope of `update` over the same rows (the learner's inline evaluations
               included, as they take its time);
  to target    the trainer's wall_s (from its start) at the first noise-free evaluation of
               learning_curve.csv at or above the target return (demo.run.TARGETS), and the
               env steps learnt from by then;
  delivery     per exported version and robot: the policy_node's publish time (the
               middleware's source timestamp) of the first Action with that policy_version,
               minus the export, i.e. the Policy message's header.stamp, set by the trainer
               just before it publishes (after actor.safetensors is written, fsynced and read
               back: that file-write-to-publish gap is measured too, from the file's mtime);
  CPU          cores used per role (trainer, sim_node, policy_node, recorder, launcher) from
               /proc, beside the machine's busy cores over the run (benchmarks/process_cpu.py).
The demo's output goes to OUT/robots-N/demo.log, its run folder beside it.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import re
import resource
import signal
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.fleet_observer import FleetObserver, delivery_summary, taken_from_log  # noqa: E402
from benchmarks.process_cpu import TreeCpu  # noqa: E402
from ddpg_ros.ros.discovery import localhost_by_default  # noqa: E402
from ddpg_ros.run_files import CURVE_CSV, POLICY_FILE, STATS_CSV, SUMMARY_JSON  # noqa: E402
from ddpg_ros.ros.names import ACTOR_TOPIC  # noqa: E402
from demo.run import TARGETS  # noqa: E402

# Beyond --time-limit, what a run may take to start (the trainer's first export, the nodes) and to stop.
SLACK_S = 180.0
# The trainer's train_stats.csv row period (the demo's is its --eval-every, 1000): four times the
# points for the rate slopes, at one mean-Q batch per row.
LOG_EVERY = 250
LOOP_NICE = 10  # the demo's default --loop-nice: the observer's thread shares the loop nodes' priority
LOOP_LINE = re.compile(r"trainer: loop (\S+): (\d+) transitions")


def demo_command(args, robots: int, out: Path) -> list[str]:
    cmd = [sys.executable, "-m", "demo", "--robots", str(robots), "--env", args.env,
           "--time-limit", str(args.time_limit), "--out", str(out)]
    if args.rate:
        cmd += ["--rate", str(args.rate)]
    if args.target_return is not None:
        cmd += ["--target-return", str(args.target_return)]
    return cmd + ["--", "--log-every", str(LOG_EVERY), *args.trainer_args]


def run_folder_of(out: Path, demo: subprocess.Popen) -> Path | None:
    """The demo's run folder (out/demo-<date>-<time>), once it made it."""
    while demo.poll() is None:
        found = sorted(out.glob("demo-*"))
        if found:
            return found[-1]
        time.sleep(0.05)
    return None


def stop_demo(demo: subprocess.Popen, timeout_s: float) -> int:
    """The demo's exit code; SIGINT (a clean stop of everything) if it is not done in `timeout_s`."""
    try:
        return demo.wait(timeout_s)
    except subprocess.TimeoutExpired:
        print("[fleet] the demo ran past its time: SIGINT", flush=True)
        demo.send_signal(signal.SIGINT)
        return demo.wait(120)


def _own_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def run_fleet(args, robots: int) -> dict:
    """One demo run of `robots` loops, observed; its figures."""
    out = args.out / f"robots-{robots}"
    out.mkdir(parents=True, exist_ok=True)
    observer = FleetObserver(ACTOR_TOPIC, [f"/robot{k}" for k in range(1, robots + 1)], LOOP_NICE)
    if observer.others_publishing(ACTOR_TOPIC):
        observer.close()
        raise SystemExit(f"[fleet] another trainer publishes on {ACTOR_TOPIC} in ROS domain {args.domain}: "
                         "choose another with --domain")
    log = (out / "demo.log").open("w")
    started = time.monotonic()
    demo = subprocess.Popen(demo_command(args, robots, out), cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    cpu, own_cpu_s = TreeCpu(demo.pid), _own_cpu_s()
    try:
        run = run_folder_of(out, demo)
        if run is not None:
            observer.actor_file = run / "trainer" / POLICY_FILE
        code = stop_demo(demo, args.time_limit + SLACK_S)
    finally:
        cpu_use = cpu.stop()
        observer_cores = (_own_cpu_s() - own_cpu_s) / cpu_use["wall_s"]
        cpu_use["cores"]["observer (this script)"] = round(observer_cores, 3)
        cpu_use["other_jobs_cores"] = round(max(cpu_use.pop("outside_tree_cores") - observer_cores, 0.0), 3)
        time.sleep(1.0)  # the last answers in flight
        observer.close()
        log.close()
    if run is None:
        raise SystemExit(f"[fleet] the demo made no run folder; see {out / 'demo.log'}")
    return {"robots": robots, "demo_exit": code, "run": str(run), "run_wall_s": round(time.monotonic() - started, 1),
            **learner_figures(run / "trainer", args.target), "loops": loop_shares(run / "logs" / "trainer.log"),
            "sims": sim_figures(run / "logs", robots),
            **delivery_summary(observer, taken_from_log(_nodes_log(run))), "cpu": cpu_use}


def _nodes_log(run: Path) -> str:
    """Every node log of the run (the launcher's, and any per node), for policy_node's 'policy version' lines."""
    return "".join(p.read_text(errors="replace") for p in sorted((run / "logs").rglob("*.log")))


def _rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with path.open(newline="") as f:
        return [{k: float(v) for k, v in row.items() if v not in ("", None)} for row in csv.DictReader(f)]


def learner_figures(trainer: Path, target: float | None) -> dict:
    """Data rate and updates/s (slopes over train_stats.csv), and when the curve first reached `target`."""
    stats = _rows(trainer / STATS_CSV)
    summary = json.loads((trainer / SUMMARY_JSON).read_text()) if (trainer / SUMMARY_JSON).exists() else {}
    figures: dict = {"updates": summary.get("updates"), "transitions": summary.get("transitions"),
                     "trainer_wall_s": summary.get("wall_s"), "stopped_by": summary.get("stopped_by")}
    if len(stats) >= 2:
        first, last = stats[0], stats[-1]
        span = last["wall_s"] - first["wall_s"]
        figures["transitions_per_s"] = round((last["transitions"] - first["transitions"]) / span, 1)
        figures["updates_per_s"] = round((last["update"] - first["update"]) / span, 1)
        figures["rates_over_s"] = [first["wall_s"], last["wall_s"]]
    curve = _rows(trainer / CURVE_CSV)
    reached = [r for r in curve if target is not None and r["eval_return_mean"] >= target]
    figures["target_return"] = target
    figures["best_eval_return"] = round(max((r["eval_return_mean"] for r in curve), default=float("nan")), 1)
    if reached:
        figures["to_target_wall_s"], figures["to_target_steps"] = reached[0]["wall_s"], int(reached[0]["step"])
    return figures


def loop_shares(trainer_log: Path) -> dict:
    """Each loop's transitions, from the trainer's closing 'loop <ns>: N transitions' lines."""
    text = trainer_log.read_text() if trainer_log.exists() else ""
    return {ns: int(n) for ns, n in LOOP_LINE.findall(text)}


def sim_figures(logs: Path, robots: int) -> dict:
    """Each robot's sim_node statistics (steps/s it achieved, steps, deadline misses), from its stats file."""
    figures = {}
    for k in range(1, robots + 1):
        path = logs / f"robot{k}" / "sim.json"
        if path.exists():
            sim = json.loads(path.read_text())
            figures[f"/robot{k}"] = {"steps": sim["steps"], "steps_per_s": round(sim["achieved_rate_hz"], 1),
                                     "deadline_misses": sim["deadline_misses"]}
    return figures


def _cell_latency(delivery: dict) -> str:
    return f"{delivery['p50_ms']:.1f} / {delivery['p99_ms']:.1f} ({delivery['n']})" if delivery.get("n") else "-"


def print_table(results: list[dict]) -> None:
    print(f"\n{'N':>2} {'transitions/s':>13} {'updates/s':>9} {'to target s (steps)':>20} "
          f"{'delivery p50 / p99 ms (n)':>26} {'write->publish p50 ms':>21}  CPU cores")
    for r in results:
        target = (f"{r['to_target_wall_s']:.0f} ({r['to_target_steps']})" if "to_target_wall_s" in r
                  else f"not reached ({r['best_eval_return']:.0f})")
        cpu, cores = r["cpu"], r["cpu"]["cores"]
        loops = cores.get("sim_node", 0) + cores.get("policy_node", 0)
        write = r["file_written_to_publish"]
        print(f"{r['robots']:>2} {r.get('transitions_per_s', float('nan')):>13.1f} "
              f"{r.get('updates_per_s', float('nan')):>9.1f} {target:>20} {_cell_latency(r['delivery']):>26} "
              f"{write.get('p50_ms', float('nan')):>21.1f}  trainer {cores.get('trainer', 0):.2f}, loops {loops:.2f}, "
              f"recorder {cores.get('recorder', 0):.2f}, observer {cores['observer (this script)']:.2f}, "
              f"other jobs {cpu['other_jobs_cores']:.2f} "
              f"(machine {cpu['machine_busy_cores']:.2f})")


def plot(results: list[dict], title: str, path: Path) -> None:
    """Data rate and updates/s, and delivery p50 / p99, against the fleet size."""
    import matplotlib
    matplotlib.use("Agg")  # no display
    import matplotlib.pyplot as plt

    robots = [r["robots"] for r in results]
    fig, (rates, latency) = plt.subplots(1, 2, figsize=(10, 4))
    rates.plot(robots, [r.get("transitions_per_s") for r in results], "o-", label="transitions/s into the learner")
    rates.plot(robots, [r.get("updates_per_s") for r in results], "s-", label="learner updates/s")
    rates.set_xlabel("robots")
    rates.legend()
    for key, style in (("p50_ms", "o-"), ("p99_ms", "s--")):
        latency.plot(robots, [r["delivery"].get(key) for r in results], style, label=f"delivery {key[:3]}")
    latency.set_xlabel("robots")
    latency.set_ylabel("ms, export (publish) to first action")
    latency.legend()
    for axis in (rates, latency):
        axis.set_xticks(robots)
        axis.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--robots", type=int, nargs="+", default=[1, 2, 4], help="one run per fleet size")
    parser.add_argument("--env", default="Pendulum-v1")
    parser.add_argument("--rate", type=float, help="each sim_node in realtime mode at this many steps/s "
                        "(default: lockstep)")
    parser.add_argument("--time-limit", type=float, default=150.0, help="seconds of training per run at most")
    parser.add_argument("--target-return", type=float, help="default: the demo's per env (demo.run.TARGETS)")
    # Outside 1..101, where the tests take theirs (tests/helpers/ros_testing.py): a test's trainer
    # and /robot1 on the benchmark's domain would be counted as the fleet's (seen here once).
    parser.add_argument("--domain", type=int, default=150, help="ROS_DOMAIN_ID of the runs (this host only)")
    parser.add_argument("--out", type=Path, default=ROOT / "runs" / "fleet-bench", help="run folders go in here")
    parser.add_argument("--json", type=Path, help="write the results here")
    parser.add_argument("--plot", type=Path, help="and a PNG of them here")
    parser.add_argument("trainer_args", nargs="*", help="after --: more `trainer bags` options (through the demo)")
    return parser


def main() -> None:
    args = build_parser().parse_args()
    args.target = args.target_return if args.target_return is not None else TARGETS.get(args.env)
    args.out = args.out / datetime.now().strftime("%Y%m%d-%H%M%S")
    os.environ["ROS_DOMAIN_ID"] = str(args.domain)  # the observer's and the demo's
    localhost_by_default()
    results = []
    for robots in args.robots:
        print(f"[fleet] {args.env}, {robots} robot(s), at most {args.time_limit:.0f} s: {args.out}", flush=True)
        results.append(run_fleet(args, robots))
        print(json.dumps(results[-1]), flush=True)
    print_table(results)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({
            "date": datetime.now().isoformat(timespec="seconds"), "command": " ".join(sys.argv),
            "cpu_count": os.cpu_count(), "env": args.env, "rate_hz": args.rate, "time_limit_s": args.time_limit,
            "export": "the Policy message's header.stamp (trainer, just before publish)",
            "runs": results}, indent=1))
    if args.plot:
        plot(results, f"fleet on {args.env}" + (f", {args.rate:g} Hz per robot" if args.rate else ", lockstep")
             + f", {os.cpu_count()} cores", args.plot)


if __name__ == "__main__":
    main()
