"""`latency`: the control loop's round-trip latency on this machine, beside the transport floor.

    latency --rate 100 --steps 10000 --record --json runs/latency/latency.json
    ros2 run ddpg_ros latency --rate 1000 --steps 10000
    latency --steps 2000 --max-p99-ratio 3 --max-p99-ms 8 --max-misses 10   # a CI gate

In one run, one after the other on the same machine:
1. the floor: a bare rclpy echo pair in two processes (ddpg_ros.ros.floor), the same
   message types, QoS and rate as the loop, no physics and no actor;
2. the loop: sim_node in realtime mode at --rate for --steps steps with policy_node (an
   untrained 256-256 actor unless --checkpoint is given: the same compute as a trained
   one), and the recorder with --record, each its own process.
Latency is what sim_node measures: from publishing observation t to receiving the action
that echoes its stamp, on its monotonic clock. A miss is a tick without a valid answer
(the floor's: a ping whose echo had not come back by the next ping).

It prints a table (p50, p90, p99, p99.9, max, misses; the loop, the floor, their ratio),
writes the JSON (`loop` and `floor`, each with p50_ms, p90_ms, p99_ms, p999_ms, max_ms and
misses) and a histogram PNG. With a budget (--max-p99-ratio, --max-p99-ms, --max-misses)
it exits 1 when the loop exceeds it. Exit 2: bad options or a part that failed to run.

Discovery stays on this host (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless set) and the
run takes its own ROS_DOMAIN_ID (--domain; default: the environment's, else one derived
from the process id), so it neither disturbs nor is disturbed by other loops.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ddpg_ros.ros.discovery import localhost_by_default
from ddpg_ros.ros.launcher import LaunchError, NodeSpec, apply_overrides, command, stop_processes

PERCENTILES = (("p50_ms", 50), ("p90_ms", 90), ("p99_ms", 99), ("p999_ms", 99.9))
COLUMNS = ("p50_ms", "p90_ms", "p99_ms", "p999_ms", "max_ms", "misses")


class RunError(RuntimeError):
    """A part of the measurement that did not run; the message says which and why."""


def summarize(samples_s: np.ndarray, misses: int, count: int | None = None) -> dict:
    v = np.asarray(samples_s, dtype=np.float64) * 1e3
    out = {"count": int(len(v) if count is None else count), "misses": int(misses)}
    if len(v) == 0:
        out.update({k: float("nan") for k, _ in PERCENTILES}, max_ms=float("nan"), mean_ms=float("nan"))
        return out
    for (key, q), value in zip(PERCENTILES, np.percentile(v, [q for _, q in PERCENTILES])):
        out[key] = float(value)
    out["max_ms"] = float(v.max())
    out["mean_ms"] = float(v.mean())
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


def load_average() -> list[float]:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return []


def make_actor(path: Path, env_id: str) -> Path:
    """An untrained actor of the modern preset (256-256) for `env_id`: the compute of a trained one."""
    import gymnasium as gym
    import torch

    from ddpg_ros.checkpoint import PolicyMeta, save_policy
    from ddpg_ros.config import make_config
    from ddpg_ros.networks import Actor

    env = gym.make(env_id)
    try:
        obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
        low, high = env.action_space.low.tolist(), env.action_space.high.tolist()
    finally:
        env.close()
    cfg = make_config("modern")
    torch.manual_seed(0)
    save_policy(path, Actor(obs_dim, act_dim, cfg.network), PolicyMeta(env_id, obs_dim, act_dim, low, high, cfg))
    return path


def env_dims(env_id: str) -> tuple[int, int]:
    from ddpg_ros.envs import make_env

    env = make_env(env_id)
    try:
        return env.observation_space.shape[0], env.action_space.shape[0]
    finally:
        env.close()


class Children:
    """Child processes of one measurement, each in its own session, logging to a file."""

    def __init__(self, env: dict, logs: Path):
        self.env = env
        self.logs = logs
        self.procs: list[tuple[str, subprocess.Popen, object]] = []

    def start(self, name: str, cmd: list[str]) -> subprocess.Popen:
        log = open(self.logs / f"{name}.log", "w")
        proc = subprocess.Popen(cmd, env=self.env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        self.procs.append((name, proc, log))
        return proc

    def log_tail(self, name: str, n: int = 2000) -> str:
        path = self.logs / f"{name}.log"
        return path.read_text()[-n:] if path.exists() else ""

    def stop(self, grace_s: float = 10.0) -> dict[str, int]:
        codes = dict(zip((name for name, _, _ in self.procs),
                         stop_processes([p for _, p, _ in self.procs], signal.SIGINT, grace_s)))
        for _, _, log in self.procs:
            log.close()
        return codes


def measure_floor(args, env: dict, work: Path, obs_dim: int, act_dim: int) -> dict:
    out = work / "floor.json"
    kids = Children(env, work)
    py = sys.executable
    try:
        kids.start("floor_echo", [py, "-m", "ddpg_ros.ros.floor", "echo", "--act-dim", str(act_dim)])
        ping = kids.start("floor_ping", [py, "-m", "ddpg_ros.ros.floor", "ping", "--rate", str(args.rate),
                                         "--steps", str(args.floor_steps), "--obs-dim", str(obs_dim),
                                         "--out", str(out)])
        try:
            code = ping.wait(args.floor_steps / args.rate * 3 + 120)
        except subprocess.TimeoutExpired:
            raise RunError(f"the floor's ping did not finish:\n{kids.log_tail('floor_ping')}")
    finally:
        kids.stop()
    if code != 0 or not out.exists():
        raise RunError(f"the floor's ping failed ({code}):\n{kids.log_tail('floor_ping')}")
    data = json.loads(out.read_text())
    samples = np.asarray(data.pop("samples_s"))
    np.save(work / "floor_latency.npy", samples)
    return {"summary": summarize(samples, data["lost"]), "samples": samples, "raw": data}


def measure_loop(args, env: dict, work: Path, checkpoint: Path) -> dict:
    sim_json, policy_json, rec_json = work / "sim.json", work / "policy.json", work / "recorder.json"
    lat_file = work / "loop_latency.npy"
    for f in (sim_json, policy_json, rec_json, lat_file):
        f.unlink(missing_ok=True)
    specs = [
        NodeSpec("policy_node", "policy_node", parameters={"checkpoint": str(checkpoint),
                                                           "stats_file": str(policy_json)}),
        NodeSpec("sim_node", "sim_node", parameters={
            "env_id": args.env, "mode": "realtime", "rate_hz": float(args.rate), "max_steps": args.steps,
            "stats_file": str(sim_json), "latency_file": str(lat_file),
            "stats_window": max(20000, args.steps + 1000)}),
    ]
    bag = None
    if args.record:
        bag = work / "bag"
        if bag.exists():
            shutil.rmtree(bag)
        specs.append(NodeSpec("recorder", "recorder", parameters={"output": str(bag), "stats_file": str(rec_json)}))
    apply_overrides(specs, args.set, None)
    kids = Children(env, work)
    codes = {}
    with tempfile.TemporaryDirectory(prefix="ddpg_ros_latency_") as tmp:
        try:
            by_name = {}
            # The recorder first and the policy before the sim: the sim waits for a policy,
            # and the recorder's transient-local subscriptions catch up from the first message.
            for spec in sorted(specs, key=lambda s: {"recorder": 0, "policy_node": 1}.get(s.name, 2)):
                by_name[spec.name] = kids.start(spec.name, command(spec, Path(tmp)))
            sim = by_name["sim_node"]
            budget = args.steps / args.rate * 2 + 180
            end = time.monotonic() + budget
            while sim.poll() is None:
                for name, proc in by_name.items():
                    if name != "sim_node" and proc.poll() is not None:
                        raise RunError(f"{name} exited ({proc.returncode}) during the run:\n{kids.log_tail(name)}")
                if time.monotonic() > end:
                    raise RunError(f"sim_node did not finish {args.steps} steps in {budget:.0f} s:\n"
                                   f"{kids.log_tail('sim_node')}")
                time.sleep(0.1)
            time.sleep(0.3)  # the last messages reach the recorder
        finally:
            codes = kids.stop()
    for name, code in codes.items():
        if code != 0:
            raise RunError(f"{name} exited with {code}:\n{kids.log_tail(name)}")
    sim_stats = json.loads(sim_json.read_text())
    scheduling = next((line.split("]: ", 1)[-1] for line in (work / "sim_node.log").read_text().splitlines()
                       if "scheduling:" in line), "")
    policy_stats = json.loads(policy_json.read_text()) if policy_json.exists() else {}
    samples = np.load(lat_file)
    out = {"summary": summarize(samples, sim_stats["deadline_misses"]), "samples": samples,
           "sim": sim_stats, "policy": policy_stats, "scheduling": scheduling}
    if args.record:
        rec = json.loads(rec_json.read_text()) if rec_json.exists() else {}
        out["recorder"] = rec
        out["bag"] = str(bag)
    return out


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
    return failures


def default_domain() -> int:
    if os.environ.get("ROS_DOMAIN_ID"):
        return int(os.environ["ROS_DOMAIN_ID"])
    return 1 + os.getpid() % 100


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="latency", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="\n\n".join(__doc__.split("\n\n")[1:]))
    parser.add_argument("--rate", type=float, default=100.0, help="loop rate in Hz (default 100)")
    parser.add_argument("--steps", type=int, default=10000, help="steps of the loop (default 10000)")
    parser.add_argument("--floor-steps", type=int, default=None, help="pings of the floor (default: --steps)")
    parser.add_argument("--env", default="HalfCheetah-v5", help="gymnasium env id (default HalfCheetah-v5)")
    parser.add_argument("--record", action="store_true", help="run the recorder too (bag in --out)")
    parser.add_argument("--checkpoint", type=Path, help="actor to run (default: an untrained 256-256 actor)")
    parser.add_argument("--json", type=Path, help="write the results here (default: OUT/latency.json)")
    parser.add_argument("--png", type=Path, help="latency histogram (default: OUT/latency.png)")
    parser.add_argument("--out", type=Path, default=Path("runs/latency"), help="folder for logs, bag, results")
    parser.add_argument("--set", "-s", action="append", default=[], metavar="NODE.PARAM=VALUE",
                        help="a node parameter, e.g. sim_node.fallback=zero (repeatable)")
    parser.add_argument("--domain", type=int, default=None, help="ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID or by pid)")
    parser.add_argument("--rt-priority", type=int, default=None, metavar="N",
                        help="SCHED_FIFO priority 1..99 for the loop's and the floor's processes alike "
                             "($DDPG_ROS_RT_PRIORITY; needs CAP_SYS_NICE; default: as the environment says)")
    parser.add_argument("--no-floor", action="store_true", help="skip the floor (ratios are then NaN)")
    budget = parser.add_argument_group("budget (exit 1 when exceeded)")
    budget.add_argument("--max-p99-ratio", type=float, help="loop p99 at most this times the floor's p99")
    budget.add_argument("--max-p99-ms", type=float, help="loop p99 at most this many ms, whatever the floor")
    budget.add_argument("--max-misses", type=int, help="at most this many deadline misses")
    return parser


def main(argv: list[str] | None = None) -> int:
    from ddpg_ros.envs import EnvError

    args = build_parser().parse_args(argv)
    if args.rate <= 0 or args.steps < 10:
        print("latency: error: --rate must be > 0 and --steps at least 10", file=sys.stderr)
        return 2
    args.floor_steps = args.floor_steps or args.steps
    domain = args.domain if args.domain is not None else default_domain()
    if not 0 <= domain <= 232:
        print(f"latency: error: --domain must be in 0..232 (0..101 is safe on Linux), got {domain}", file=sys.stderr)
        return 2
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain), "PYTHONUNBUFFERED": "1"}
    localhost_by_default(env)
    if args.rt_priority is not None:
        env["DDPG_ROS_RT_PRIORITY"] = str(args.rt_priority)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    json_path = args.json or out / "latency.json"
    png_path = args.png or out / "latency.png"
    try:
        apply_overrides([NodeSpec("policy_node", "policy_node"), NodeSpec("sim_node", "sim_node"),
                         NodeSpec("recorder", "recorder")], args.set, None)
        obs_dim, act_dim = env_dims(args.env)
        checkpoint = args.checkpoint or make_actor(out / "actor.safetensors", args.env)
    except (LaunchError, ValueError) as exc:
        print(f"latency: error: {exc}", file=sys.stderr)
        return 2
    except EnvError as exc:
        print(f"latency: error: {exc}", file=sys.stderr)
        return 2

    load_start = load_average()
    print(f"latency: {args.env} at {args.rate:g} Hz, {args.steps} steps{' with the recorder' if args.record else ''};"
          f" ROS_DOMAIN_ID={domain} discovery={env['ROS_AUTOMATIC_DISCOVERY_RANGE']}; load average {load_start}",
          flush=True)
    try:
        if args.no_floor:
            floor = {"summary": summarize(np.array([]), 0, 0), "samples": np.array([])}
        else:
            print(f"latency: floor, {args.floor_steps} pings (about {args.floor_steps / args.rate:.0f} s)", flush=True)
            floor = measure_floor(args, env, out, obs_dim, act_dim)
        print(f"latency: loop, {args.steps} steps (about {args.steps / args.rate:.0f} s)", flush=True)
        loop = measure_loop(args, env, out, checkpoint)
    except RunError as exc:
        print(f"latency: error: {exc}", file=sys.stderr)
        return 2
    sim, policy = loop["sim"], loop["policy"]
    result = {
        "config": {"env": args.env, "rate_hz": args.rate, "steps": args.steps, "floor_steps": args.floor_steps,
                   "record": args.record, "checkpoint": str(checkpoint), "domain": domain, "set": args.set,
                   "rt_priority": env.get("DDPG_ROS_RT_PRIORITY", ""), "scheduling": loop.get("scheduling", ""),
                   "cpus": os.cpu_count()},
        "loop": loop["summary"], "floor": floor["summary"],
        "ratio": ratios(loop["summary"], floor["summary"]),
        "achieved_rate_hz": sim.get("achieved_rate_hz"), "overruns": sim.get("overruns"),
        "episodes": sim.get("episodes"), "policy_answered": policy.get("answered"),
        "rejected": sim.get("rejected"), "tick_lateness_ms": sim.get("tick_lateness_ms"),
        "policy_compute_us": policy.get("compute_us"), "policy_inference_us": policy.get("inference_us"),
        "floor_late_echoes": floor.get("raw", {}).get("late", 0),
        "load_average_start": load_start, "load_average_end": load_average(),
    }
    if args.record:
        result["recorder"] = loop.get("recorder")
    failures = check_budget(result, args)
    result["budget"] = {"max_p99_ratio": args.max_p99_ratio, "max_p99_ms": args.max_p99_ms,
                        "max_misses": args.max_misses, "failures": failures}
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(result, indent=2))
    histogram(png_path, loop["samples"], floor["samples"], result)

    print(table(result))
    comp = policy.get("compute_us") or {}
    print(f"achieved {sim.get('achieved_rate_hz', 0):.2f} Hz, overruns {sim.get('overruns')}, "
          f"rejected {sim.get('rejected')}; policy compute us p50 {comp.get('p50', float('nan')):.1f} "
          f"p99 {comp.get('p99', float('nan')):.1f}; load average {load_start} -> {result['load_average_end']}")
    if args.record:
        print(f"recorder: {result.get('recorder', {}).get('messages')} in {loop.get('bag')}")
    print(f"sim_node {result['config']['scheduling'] or 'scheduling: ?'}")
    print(f"latency: wrote {json_path} and {png_path}")
    if failures:
        for f in failures:
            print(f"latency: budget exceeded: {f}", file=sys.stderr)
        return 1
    if any(v is not None for v in (args.max_p99_ratio, args.max_p99_ms, args.max_misses)):
        print("latency: within budget")
    return 0


if __name__ == "__main__":
    sys.exit(main())
