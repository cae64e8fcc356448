"""`latency`: the control loop's round-trip latency on this machine, beside the transport floor.

    latency --rate 100 --steps 10000 --record --json runs/latency/latency.json
    ros2 run ddpg_ros latency --rate 1000 --steps 10000
    latency --steps 2000 --max-p99-ratio 3 --max-p99-ms 8 --max-misses 10   # a CI gate

In one run, one after the other on the same machine:
1. the floor: a bare rclpy echo pair in two processes (latency.transport_floor), the same
   message types, QoS and rate as the loop, no physics and no actor;
2. the loop: sim_node in realtime mode at --rate for --steps steps with policy_node (an
   untrained 256-256 actor unless --checkpoint is given: the same compute as a trained
   one), and the recorder with --record, each its own process.
Latency is what sim_node measures: from publishing observation t to receiving the action
that echoes its stamp, on its monotonic clock (with --interface ros2_control: from publishing
joint_states to receiving the Float64MultiArray command that follows). A miss is a tick without a valid answer
(the floor's: a ping whose echo had not come back by the next ping).

It prints a table (p50, p90, p99, p99.9, max, misses; the loop, the floor, their ratio) and
the tick profile (where the round trip's microseconds go: the sim's physics and publishing,
policy_node's compute and actor call, the transport), writes the JSON (`loop` and `floor`,
each with p50_ms, p90_ms, p99_ms, p999_ms, max_ms and misses; `profile_us`) and a histogram
PNG. With a budget (--max-p99-ratio, --max-p99-ms, --max-misses, --min-rate) it exits 1 when
the loop exceeds it. Exit 2: bad options or a part that failed to run.

Discovery stays on this host (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless set) and the
run takes its own ROS_DOMAIN_ID (--domain; default: the environment's, else one derived
from the process id), so it neither disturbs nor is disturbed by other loops.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

from ddpg_ros.envs import env_dims
from ddpg_ros.errors import UserInputError
from ddpg_ros.ros.discovery import default_domain, localhost_by_default
from ddpg_ros.ros.launch_description import NodeSpec, apply_overrides
from ddpg_ros.ros.scheduling import PRIORITY_VARIABLE
from ddpg_ros.run_files import POLICY_FILE
from latency.measure import RunError, make_actor, measure_floor, measure_loop, write_interface
from latency.report import (check_budget, histogram, load_average, profile_table, ratios, summary_ms, table,
                            tick_profile)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="latency", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="\n\n".join(__doc__.split("\n\n")[1:]))
    parser.add_argument("--rate", type=float, default=100.0, help="loop rate in Hz (default 100)")
    parser.add_argument("--steps", type=int, default=10000, help="steps of the loop (default 10000)")
    parser.add_argument("--floor-steps", type=int, default=None, help="pings of the floor (default: --steps)")
    parser.add_argument("--env", default="HalfCheetah-v5",
                        help="gymnasium env id or a task file (.yaml; default HalfCheetah-v5)")
    parser.add_argument("--interface", choices=("ddpg_ros", "ros2_control"), default="ddpg_ros",
                        help="ros2_control: the loop speaks joint_states and forward_command_controller/commands "
                             "(policy_node with the env's `trainer interface` file); latency is from joint_states "
                             "published to the command that follows (MuJoCo envs only)")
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
    budget.add_argument("--min-rate", type=float, metavar="FRACTION",
                        help="the sim's achieved rate at least this fraction of --rate (e.g. 0.95)")
    return parser


def child_environment(args, domain: int) -> dict:
    """The environment of every child: its own domain, this host only, the asked-for scheduling."""
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain), "PYTHONUNBUFFERED": "1"}
    localhost_by_default(env)
    if args.rt_priority is not None:
        env[PRIORITY_VARIABLE] = str(args.rt_priority)
    return env


def check_args(args) -> int:
    """The ROS domain to run in; UserInputError for options the tool cannot run with."""
    if args.rate <= 0 or args.steps < 10:
        raise UserInputError("--rate must be > 0 and --steps at least 10")
    domain = args.domain if args.domain is not None else default_domain()
    if not 0 <= domain <= 232:
        raise UserInputError(f"--domain must be in 0..232 (0..101 is safe on Linux), got {domain}")
    apply_overrides([NodeSpec("policy_node", "policy_node"), NodeSpec("sim_node", "sim_node"),
                     NodeSpec("recorder", "recorder")], args.set, None)
    return domain


def measure(args, env: dict, checkpoint: Path, obs_dim: int, act_dim: int) -> tuple[dict, dict]:
    """(floor, loop), one after the other; RunError when a part did not run."""
    if args.no_floor:
        floor = {"summary": summary_ms(np.array([]), 0, 0), "samples": np.array([])}
    else:
        print(f"latency: floor, {args.floor_steps} pings (about {args.floor_steps / args.rate:.0f} s)", flush=True)
        floor = measure_floor(args, env, args.out, obs_dim, act_dim)
    print(f"latency: loop, {args.steps} steps (about {args.steps / args.rate:.0f} s)", flush=True)
    return floor, measure_loop(args, env, args.out, checkpoint)


def build_result(args, env: dict, domain: int, checkpoint: Path, floor: dict, loop: dict, load_start) -> dict:
    sim, policy = loop["sim"], loop["policy"]
    result = {
        "config": {"env": args.env, "rate_hz": args.rate, "steps": args.steps, "floor_steps": args.floor_steps,
                   "record": args.record, "interface": args.interface, "checkpoint": str(checkpoint), "domain": domain, "set": args.set,
                   "rt_priority": env.get(PRIORITY_VARIABLE, ""), "scheduling": loop.get("scheduling", ""),
                   "cpus": os.cpu_count()},
        "loop": loop["summary"], "floor": floor["summary"],
        "ratio": ratios(loop["summary"], floor["summary"]),
        "achieved_rate_hz": sim.get("achieved_rate_hz"), "overruns": sim.get("overruns"),
        "episodes": sim.get("episodes"), "policy_answered": policy.get("answered"),
        "rejected": sim.get("rejected"), "tick_lateness_ms": sim.get("tick_lateness_ms"),
        "sim_physics_us": sim.get("physics_us"), "sim_publish_us": sim.get("publish_us"),
        "policy_compute_us": policy.get("compute_us"), "policy_inference_us": policy.get("inference_us"),
        "floor_late_echoes": floor.get("raw", {}).get("late", 0),
        "load_average_start": load_start, "load_average_end": load_average(),
    }
    result["profile_us"] = tick_profile(result)
    if args.record:
        result["recorder"] = loop.get("recorder")
    failures = check_budget(result, args)
    result["budget"] = {"max_p99_ratio": args.max_p99_ratio, "max_p99_ms": args.max_p99_ms,
                        "max_misses": args.max_misses, "min_rate": args.min_rate, "failures": failures}
    return result


def print_result(result: dict, loop: dict, json_path: Path, png_path: Path) -> None:
    sim, policy, cfg = loop["sim"], loop["policy"], result["config"]
    print(table(result))
    comp = policy.get("compute_us") or {}
    print(f"achieved {sim.get('achieved_rate_hz', 0):.2f} Hz, overruns {sim.get('overruns')}, "
          f"rejected {sim.get('rejected')}; policy compute us p50 {comp.get('p50', float('nan')):.1f} "
          f"p99 {comp.get('p99', float('nan')):.1f}; load average {result['load_average_start']} -> "
          f"{result['load_average_end']}")
    if cfg["record"]:
        print(f"recorder: {(result.get('recorder') or {}).get('messages')} in {loop.get('bag')}")
    print(f"sim_node {cfg['scheduling'] or 'scheduling: ?'}")
    print(profile_table(result["profile_us"]))
    print(f"latency: wrote {json_path} and {png_path}")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    args.floor_steps = args.floor_steps or args.steps
    try:
        domain = check_args(args)
        env = child_environment(args, domain)
        args.out.mkdir(parents=True, exist_ok=True)
        obs_dim, act_dim = env_dims(args.env)
        checkpoint = args.checkpoint or make_actor(args.out / POLICY_FILE, args.env)
        args.interface_file = write_interface(args.out, args.env) if args.interface == "ros2_control" else None
    except UserInputError as exc:  # a bad option, --set, env id or --checkpoint
        print(f"latency: error: {exc}", file=sys.stderr)
        return 2
    load_start = load_average()
    print(f"latency: {args.env} at {args.rate:g} Hz, {args.steps} steps{' with the recorder' if args.record else ''};"
          f" ROS_DOMAIN_ID={domain} discovery={env['ROS_AUTOMATIC_DISCOVERY_RANGE']}; load average {load_start}",
          flush=True)
    try:
        floor, loop = measure(args, env, checkpoint, obs_dim, act_dim)
    except RunError as exc:
        print(f"latency: error: {exc}", file=sys.stderr)
        return 2
    result = build_result(args, env, domain, checkpoint, floor, loop, load_start)
    json_path, png_path = args.json or args.out / "latency.json", args.png or args.out / "latency.png"
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(result, indent=2))
    histogram(png_path, loop["samples"], floor["samples"], result)
    print_result(result, loop, json_path, png_path)
    for failure in result["budget"]["failures"]:
        print(f"latency: budget exceeded: {failure}", file=sys.stderr)
    if result["budget"]["failures"]:
        return 1
    if any(v is not None for v in (args.max_p99_ratio, args.max_p99_ms, args.max_misses, args.min_rate)):
        print("latency: within budget")
    return 0
