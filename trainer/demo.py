"""`make demo`: the closed loop, learning while it runs.

    python -m trainer.demo [--env Pendulum-v1] [--time-limit 300] [--out runs]

Four processes, the mission's data path end to end:
  trainer bags --watch   exports a freshly initialised actor, then learns from the bags as
                         they grow, exports a new actor every --export-every updates and
                         evaluates it noise-free every --eval-every updates (the printed
                         learning curve);
  recorder               records observation and action into RUN/bags/loop (split by time);
  policy_node            answers each observation with the current actor plus exploration
                         noise, and hot-reloads every new actor the trainer exports;
  sim_node (lockstep)    steps the env as soon as each answer arrives.
The three nodes are started by the pip launcher (ddpg_ros.ros.launcher) from a launch
description written to RUN/loop.yaml; their logs go to RUN/logs/. The run ends when the
evaluation reaches --target-return, after --updates, or at --time-limit; then the nodes are
stopped (SIGINT, through the launcher) and the run folder keeps the bags, the final actor
and training checkpoint, and the learning curve (CSV and PNG).

Exit status 0 when everything ran and stopped cleanly, 130 after a Ctrl-C (SIGINT or SIGTERM)
that stopped everything cleanly, 1 otherwise.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import signal
import subprocess
import sys
import threading
import time
from datetime import datetime
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]

# Stop targets per env: a run counts as learned well past the untrained return.
TARGETS = {"Pendulum-v1": -200.0, "MountainCarContinuous-v0": 90.0, "HalfCheetah-v5": 3000.0,
           "Hopper-v5": 1500.0}


def launch_description(args, run: Path) -> dict:
    return {"nodes": [
        {"executable": "sim_node", "namespace": args.namespace, "parameters": {
            "env_id": args.env, "mode": "lockstep", "seed": args.seed, "action_timeout": 0.5,
            "publish_joint_states": False, "stats_file": str(run / "logs" / "sim.json")}},
        {"executable": "recorder", "namespace": args.namespace, "parameters": {
            "output": str(run / "bags" / "loop"), "max_file_duration": float(args.split_s),
            "flush_period": 0.5, "stats_file": str(run / "logs" / "recorder.json")}},
        {"executable": "policy_node", "namespace": args.namespace, "parameters": {
            "checkpoint": str(run / "trainer" / "actor.safetensors"), "exploration": args.exploration,
            "exploration_sigma": float(args.exploration_sigma), "seed": args.seed, "watch_checkpoint": True,
            "watch_period": 0.25, "stats_file": str(run / "logs" / "policy.json")}},
    ]}


def trainer_command(args, run: Path) -> list[str]:
    cmd = [sys.executable, "-m", "trainer.cli", "bags", "--watch", str(run / "bags"), "--env", args.env,
           "--out", str(run / "trainer"), "--updates", str(args.updates), "--export-every", str(args.export_every),
           "--eval-every", str(args.eval_every), "--eval-episodes", str(args.eval_episodes),
           "--log-every", str(args.eval_every), "--seed", str(args.seed), "--threads", "1",
           "--time-limit", str(args.time_limit), "--no-progress", "--poll-every", "0.5"]
    if args.target_return is not None:
        cmd += ["--target-return", str(args.target_return)]
    if args.max_updates_per_transition:
        cmd += ["--max-updates-per-transition", str(args.max_updates_per_transition)]
    return cmd + list(args.trainer_args)


def _pump(stream, sink, log_file, prefix: str = "") -> None:
    for line in iter(stream.readline, ""):
        log_file.write(line)
        log_file.flush()
        if sink is not None:
            sink.write(prefix + line)
            sink.flush()


def _stop(proc: subprocess.Popen, name: str, grace_s: float) -> int:
    """SIGINT, then SIGTERM, then SIGKILL; the exit code."""
    for sig, wait_s in ((signal.SIGINT, grace_s), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
        if proc.poll() is not None:
            break
        if sig != signal.SIGINT:
            print(f"[demo] {name} did not stop; sending {sig.name}", flush=True)
        proc.send_signal(sig)
        try:
            proc.wait(wait_s)
        except subprocess.TimeoutExpired:
            pass
    return proc.wait()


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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="demo", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Pendulum-v1")
    parser.add_argument("--out", type=Path, default=ROOT / "runs", help="the run folder goes in here")
    parser.add_argument("--time-limit", type=float, default=300.0, help="seconds of training at most")
    parser.add_argument("--updates", type=int, default=1_000_000)
    parser.add_argument("--target-return", type=float, help="stop once reached (default: per env, see TARGETS)")
    parser.add_argument("--export-every", type=int, default=250)
    parser.add_argument("--eval-every", type=int, default=1000)
    parser.add_argument("--eval-episodes", type=int, default=5)
    parser.add_argument("--max-updates-per-transition", type=float, default=1.0)
    parser.add_argument("--exploration", default="gaussian", choices=("none", "gaussian", "ou", "param"))
    parser.add_argument("--exploration-sigma", type=float, default=0.2)
    parser.add_argument("--split-s", type=float, default=30.0, help="the recorder starts a new .mcap this often")
    parser.add_argument("--loop-nice", type=int, default=10,
                        help="nice value of the three nodes: in lockstep they would take every cycle the "
                             "trainer leaves, and the trainer is what the demo waits for (0: same priority)")
    parser.add_argument("--namespace", default="/demo")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("trainer_args", nargs="*", help="after --: more `trainer bags` options (e.g. --preset paper)")
    args = parser.parse_args(argv)
    if args.target_return is None:
        args.target_return = TARGETS.get(args.env)

    run = args.out / datetime.now().strftime("demo-%Y%m%d-%H%M%S")
    (run / "bags").mkdir(parents=True)
    (run / "logs").mkdir()
    (run / "loop.yaml").write_text(yaml.safe_dump(launch_description(args, run), sort_keys=False))
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    print(f"[demo] {args.env}: sim_node (lockstep) -> policy_node ({args.exploration} exploration, "
          f"sigma {args.exploration_sigma}) -> recorder -> trainer bags --watch; run folder {run}", flush=True)
    print(f"[demo] stops at eval return >= {args.target_return}, {args.updates} updates or {args.time_limit:.0f} s; "
          f"node logs in {run / 'logs'}", flush=True)

    stop: list[int] = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, frame: stop.append(signum))

    started = time.monotonic()
    trainer_log = open(run / "logs" / "trainer.log", "w")
    # Own sessions: a Ctrl-C reaches this process only, which stops the children in order.
    trainer = subprocess.Popen(trainer_command(args, run), env=env, cwd=ROOT, stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True, bufsize=1, start_new_session=True)
    pump = threading.Thread(target=_pump, args=(trainer.stdout, sys.stdout, trainer_log), daemon=True)
    pump.start()
    launcher = None
    launcher_log = open(run / "logs" / "launcher.log", "w")
    ok = True
    try:
        actor = run / "trainer" / "actor.safetensors"
        while not actor.exists() and trainer.poll() is None and not stop:
            time.sleep(0.1)
        if not actor.exists():
            print("[demo] the trainer exited before exporting an actor; see above", flush=True)
            return 1
        launcher = subprocess.Popen(
            [sys.executable, "-m", "ddpg_ros.ros.launcher", str(run / "loop.yaml")], env=env, cwd=run,
            stdout=launcher_log, stderr=subprocess.STDOUT, start_new_session=True,
            preexec_fn=(lambda: os.nice(args.loop_nice)) if args.loop_nice else None)
        while trainer.poll() is None and not stop:
            if launcher.poll() is not None:
                print(f"[demo] the loop stopped (launcher exit code {launcher.returncode}); "
                      f"see {run / 'logs' / 'launcher.log'}", flush=True)
                ok = False
                break
            time.sleep(0.2)
        if stop:
            print(f"[demo] {signal.Signals(stop[0]).name}: stopping", flush=True)
    finally:
        trainer_code = _stop(trainer, "trainer", grace_s=60.0)
        pump.join(5)
        launcher_code = _stop(launcher, "launcher", grace_s=30.0) if launcher is not None else 0
        trainer_log.close()
        launcher_log.close()
    if trainer_code not in (0, 130) or (trainer_code == 130 and not stop):
        print(f"[demo] trainer exit code {trainer_code}", flush=True)
        ok = False
    if launcher_code != 0:
        print(f"[demo] launcher exit code {launcher_code} (a node failed or did not stop); "
              f"see {run / 'logs' / 'launcher.log'}", flush=True)
        ok = False

    rows = print_curve(run / "trainer" / "learning_curve.csv")
    bag = run / "bags" / "loop"
    files = sorted(bag.glob("*.mcap"))
    size = sum(f.stat().st_size for f in files)
    meta = yaml.safe_load((bag / "metadata.yaml").read_text()) if (bag / "metadata.yaml").exists() else {}
    count = meta.get("rosbag2_bagfile_information", {}).get("message_count", "?")
    print(f"\n[demo] {time.monotonic() - started:.0f} s; bags: {bag} ({len(files)} .mcap files, {size / 1e6:.1f} MB, "
          f"{count} messages)", flush=True)
    try:
        sim = json.loads((run / "logs" / "sim.json").read_text())
        rec = json.loads((run / "logs" / "recorder.json").read_text())
        published = sim["steps"] + sim["episodes"]
        recorded = rec["messages"].get(f"{args.namespace.rstrip('/')}/observation", 0)
        print(f"[demo] the sim published {published} observations in {sim['steps']} steps "
              f"({sim['achieved_rate_hz']:.0f} steps/s); the recorder has {recorded} of them"
              + ("" if recorded >= published else " (the nodes stop together: one in flight at the stop can miss it)"),
              flush=True)
    except (OSError, KeyError, TypeError, ValueError):
        pass
    print(f"[demo] final actor {run / 'trainer' / 'actor.safetensors'}, training checkpoint "
          f"{run / 'trainer' / 'checkpoint.safetensors'}, curve {run / 'trainer' / 'learning_curve.png'}", flush=True)
    if rows:
        first, best = float(rows[0]["eval_return_mean"]), max(float(r["eval_return_mean"]) for r in rows)
        print(f"[demo] noise-free return: first evaluation {first:.1f}, best {best:.1f}, "
              f"last {float(rows[-1]['eval_return_mean']):.1f}", flush=True)
    print("[demo] all processes stopped cleanly" if ok else "[demo] FAILED", flush=True)
    if not ok:
        return 1
    return 130 if stop else 0


if __name__ == "__main__":
    sys.exit(main())
