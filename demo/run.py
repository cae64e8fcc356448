"""`make demo`: the closed loop, learning while it runs.

    python -m demo [--env Pendulum-v1] [--time-limit 300] [--out runs] [--robots N]

Four processes, the mission's data path end to end:
  trainer bags --watch   exports a freshly initialised actor, then learns from the bags as
                         they grow, exports a new actor every --export-every updates and
                         evaluates it noise-free every --eval-every updates (the printed
                         learning curve); each export is also published on ACTOR_TOPIC
                         (--publish-actor), signed with the run's own key (--signing-key
                         RUN/keys/learner.key, made at the start as `trainer keys` makes one);
  recorder               records observation and action into RUN/bags/loop (split by time);
  policy_node            answers each observation with the current actor plus exploration
                         noise, and takes every actor the trainer publishes (actor_topic),
                         signed by the run's key (trusted_keys RUN/keys/learner.pub; the newest
                         version in its actor_state file): trainer and loop share the ROS
                         domain and the run's public key, no other file;
  sim_node               steps the env as soon as each answer arrives (lockstep), or at a
                         fixed --rate (realtime), so that the data comes no faster than the
                         learner's updates: lockstep HalfCheetah makes ~1000 steps/s, the
                         learner ~150 updates/s on one thread.
With --robots N, a fleet: N sim_node + policy_node pairs in /robot1 .. /robotN (seeds
--seed + k), one recorder in the root namespace recording them all into the one bag
(namespaces:=[...]), and the one trainer, whose actors every policy_node takes.
The nodes are started by the pip launcher (launcher/) from a launch description written to
RUN/loop.yaml; the logs go to RUN/logs/ (a fleet's loops' stats files to RUN/logs/robot<k>/),
and the report at the end gives each loop's steps, deadline misses and actor version. The run ends when the
evaluation reaches --target-return, after --updates, or at --time-limit; then the nodes are
stopped (SIGINT, through the launcher) and the run folder keeps the bags, the final actor
and training checkpoint, and the learning curve (CSV and PNG); then `trainer eval --video` records
the final actor's first episode into RUN/trainer/videos/final.mp4 (MuJoCo envs; --no-video: none).

Exit status 0 when everything ran and stopped cleanly, 130 after a Ctrl-C (SIGINT or SIGTERM)
that stopped everything cleanly, 1 otherwise.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
import time
from datetime import datetime
from pathlib import Path

import yaml

from ddpg_ros.processes import carry_nice_into_session, stop_processes
from ddpg_ros.ros.names import ACTOR_TOPIC
from ddpg_ros.run_files import FINAL_CLIP, POLICY_FILE, VIDEOS_DIR
from ddpg_ros.signing import generate_keys
from ddpg_ros.task.task_file import is_task_path
from demo.report import LoopFiles, report

ROOT = Path(__file__).resolve().parents[1]

KEY_NAME = "learner"  # RUN/keys/learner.key signs the run's actors, RUN/keys/learner.pub is trusted

# Stop targets per env: a run counts as learned well past the untrained return.
TARGETS = {"Pendulum-v1": -200.0, "MountainCarContinuous-v0": 90.0, "HalfCheetah-v5": 3000.0,
           "Hopper-v5": 1500.0}


def run_env_id(env_id: str) -> str:
    """`env_id` as every process of the run reads it: a task file by its absolute path, since the
    trainer runs in the repository and the loop's nodes in the run folder, neither in the caller's."""
    return str(Path(env_id).expanduser().resolve()) if is_task_path(env_id) else env_id


def sim_mode(args) -> dict:
    if args.rate:
        return {"mode": "realtime", "rate_hz": float(args.rate)}
    return {"mode": "lockstep", "action_timeout": 0.5}


def loops(args, run: Path) -> list[LoopFiles]:
    """The run's control loops: --robots N's /robot1 .. /robotN, each with its own seed and stats
    folder, or the one loop in --namespace, its stats files in RUN/logs as before fleets."""
    if args.robots is None:
        return [LoopFiles(args.namespace, args.seed, run / "logs")]
    return [LoopFiles(f"/robot{k}", args.seed + k, run / "logs" / f"robot{k}") for k in range(1, args.robots + 1)]


def launch_description(args, run: Path) -> dict:
    """Every loop's sim_node, the recorder (a fleet's in the root namespace, recording each loop's
    namespace), every loop's policy_node."""
    fleet = loops(args, run)
    recorder = {"output": str(run / "bags" / "loop"), "max_file_duration": float(args.split_s),
                "flush_period": 0.5, "stats_file": str(run / "logs" / "recorder.json")}
    if args.robots is not None:
        recorder["namespaces"] = [loop.namespace for loop in fleet]
    return {"nodes": [
        *({"executable": "sim_node", "namespace": loop.namespace, "parameters": {
            "env_id": args.env, **sim_mode(args), "seed": loop.seed, "wait_for_recorder": True,
            "publish_joint_states": False, "stats_file": str(loop.sim_stats)}} for loop in fleet),
        {"executable": "recorder", "namespace": args.namespace if args.robots is None else "",
         "parameters": recorder},
        *({"executable": "policy_node", "namespace": loop.namespace, "parameters": {
            "actor_topic": ACTOR_TOPIC, "trusted_keys": [str(run / "keys" / f"{KEY_NAME}.pub")],
            "actor_state": str(loop.actor_state), "exploration": args.exploration,
            "exploration_sigma": float(args.exploration_sigma), "seed": loop.seed,
            "stats_file": str(loop.policy_stats)}} for loop in fleet),
    ]}


def trainer_command(args, run: Path) -> list[str]:
    cmd = [sys.executable, "-m", "trainer.cli", "bags", "--watch", str(run / "bags"), "--env", args.env,
           "--out", str(run / "trainer"), "--updates", str(args.updates), "--export-every", str(args.export_every),
           "--eval-every", str(args.eval_every), "--eval-episodes", str(args.eval_episodes),
           "--log-every", str(args.eval_every), "--seed", str(args.seed), "--threads", "1",
           "--time-limit", str(args.time_limit), "--no-progress", "--poll-every", "0.5",
           "--publish-actor", ACTOR_TOPIC, "--signing-key", str(run / "keys" / f"{KEY_NAME}.key")]
    if args.target_return is not None:
        cmd += ["--target-return", str(args.target_return)]
    if args.max_updates_per_transition:
        cmd += ["--max-updates-per-transition", str(args.max_updates_per_transition)]
    return cmd + list(args.trainer_args)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="demo", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Pendulum-v1", help="gymnasium id, or a task file (.yaml)")
    parser.add_argument("--out", type=Path, default=ROOT / "runs", help="the run folder goes in here")
    parser.add_argument("--time-limit", type=float, default=300.0, help="seconds of training at most")
    parser.add_argument("--updates", type=int, default=1_000_000)
    parser.add_argument("--rate", type=float, help="run sim_node in realtime mode at this many steps/s "
                        "(default: lockstep, as fast as the policy answers)")
    parser.add_argument("--target-return", type=float, help="stop once reached (default: per env, see TARGETS)")
    parser.add_argument("--export-every", type=int, default=250)
    parser.add_argument("--eval-every", type=int, default=1000)
    parser.add_argument("--eval-episodes", type=int, default=5)
    parser.add_argument("--max-updates-per-transition", type=float, default=1.0)
    parser.add_argument("--exploration", default="gaussian", choices=("none", "gaussian", "ou", "param"))
    parser.add_argument("--exploration-sigma", type=float, default=0.2)
    parser.add_argument("--split-s", type=float, default=30.0, help="the recorder starts a new .mcap this often")
    parser.add_argument("--loop-nice", type=int,
                        help="nice value of the nodes (default: 10 in lockstep, where they would take every "
                             "cycle the trainer leaves and the trainer is what the demo waits for; 0 with "
                             "--rate, where a tick is due on time: 4 HalfCheetah loops at 100 Hz and nice 10 "
                             "ran at 74 steps/s with 26 %% of ticks missed)")
    parser.add_argument("--robots", type=int, metavar="N",
                        help="a fleet: N loops in /robot1 .. /robotN, one recorder, one trainer (default: one loop "
                             "in --namespace)")
    parser.add_argument("--namespace", help="the one loop's namespace (default /demo; not with --robots)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-video", action="store_true",
                        help="no clip of the final actor (RUN/trainer/videos/final.mp4; HalfCheetah's takes 20-30 s)")
    parser.add_argument("trainer_args", nargs="*", help="after --: more `trainer bags` options (e.g. --preset paper)")
    return parser


def _pump(stream, sink, log_file) -> None:
    for line in iter(stream.readline, ""):
        log_file.write(line)
        log_file.flush()
        sink.write(line)
        sink.flush()


class Demo:
    """The run's processes: the trainer first, the loop (through the launcher) once an actor exists."""

    def __init__(self, args, run: Path):
        self.args, self.run = args, run
        self.env = {**os.environ, "PYTHONUNBUFFERED": "1",
                    "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
        self.env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        self.stop: list[int] = []
        self.trainer: subprocess.Popen | None = None
        self.pump: threading.Thread | None = None
        self.launcher: subprocess.Popen | None = None
        self.logs = [open(run / "logs" / "trainer.log", "w"), open(run / "logs" / "launcher.log", "w")]

    def _on_signal(self, signum, frame) -> None:
        self.stop.append(signum)

    def start_trainer(self) -> None:
        # Own sessions: a Ctrl-C reaches this process only, which stops the children in order.
        self.trainer = subprocess.Popen(trainer_command(self.args, self.run), env=self.env, cwd=ROOT,
                                        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1,
                                        start_new_session=True)
        self.pump = threading.Thread(target=_pump, args=(self.trainer.stdout, sys.stdout, self.logs[0]), daemon=True)
        self.pump.start()

    def start_loop_once_exported(self) -> bool:
        """Wait for the trainer's first actor, then start the loop (its policy_node gets that actor
        from the topic's transient-local history); False if no actor came."""
        actor = self.run / "trainer" / POLICY_FILE
        while not actor.exists() and self.trainer.poll() is None and not self.stop:
            time.sleep(0.1)
        if not actor.exists():
            print("[demo] the trainer exited before exporting an actor; see above", flush=True)
            return False
        nice = self.args.loop_nice if self.args.loop_nice is not None else (0 if self.args.rate else 10)
        self.launcher = subprocess.Popen(
            [sys.executable, "-m", "launcher", str(self.run / "loop.yaml")], env=self.env, cwd=self.run,
            stdout=self.logs[1], stderr=subprocess.STDOUT, start_new_session=True,
            preexec_fn=(lambda: (os.nice(nice), carry_nice_into_session())) if nice else None)
        return True

    def wait(self) -> bool:
        """Until the trainer stops (target, updates, time limit) or a signal; False if the loop died first."""
        while self.trainer.poll() is None and not self.stop:
            if self.launcher.poll() is not None:
                print(f"[demo] the loop stopped (launcher exit code {self.launcher.returncode}); "
                      f"see {self.run / 'logs' / 'launcher.log'}", flush=True)
                return False
            time.sleep(0.2)
        if self.stop:
            print(f"[demo] {signal.Signals(self.stop[0]).name}: stopping", flush=True)
        return True

    def stop_all(self) -> tuple[int, int]:
        """The trainer first (it exports its last actor), then the loop; their exit codes."""
        def log(message: str) -> None:
            print(f"[demo] {message}", flush=True)

        trainer_code = launcher_code = 0
        if self.trainer is not None:
            trainer_code = stop_processes([self.trainer], grace_s=60.0, escalation_s=5.0, log=log)[0]
            self.pump.join(5)
        if self.launcher is not None:
            launcher_code = stop_processes([self.launcher], grace_s=30.0, escalation_s=5.0, log=log)[0]
        for f in self.logs:
            f.close()
        return trainer_code, launcher_code

    def run_all(self) -> tuple[bool, int, int]:
        """(the loop ran to the end, trainer exit code, launcher exit code)."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._on_signal)
        ok = False
        try:
            self.start_trainer()
            ok = self.start_loop_once_exported() and self.wait()
        finally:
            trainer_code, launcher_code = self.stop_all()
        return ok, trainer_code, launcher_code


def prepare_run_folder(args) -> Path:
    # Absolute: the trainer runs in the repository and the launcher in the run folder, so a
    # relative --out would name two other folders (and the launcher would find no loop.yaml).
    run = args.out.expanduser().resolve() / datetime.now().strftime("demo-%Y%m%d-%H%M%S")
    (run / "bags").mkdir(parents=True)
    (run / "logs").mkdir()
    generate_keys(run / "keys", KEY_NAME)  # the run's own: a fresh folder holds none
    for loop in loops(args, run):
        loop.logs.mkdir(exist_ok=True)
    (run / "loop.yaml").write_text(yaml.safe_dump(launch_description(args, run), sort_keys=False))
    return run


def record_final_clip(args, demo: Demo) -> None:
    """The final actor's first episode as a clip, by `trainer eval --video` (its lines shown): the
    loop's lines say what it learned, this what it does. Not after a Ctrl-C, nor with --no-video."""
    actor = demo.run / "trainer" / POLICY_FILE
    if args.no_video or demo.stop or not actor.exists():
        return
    clip = demo.run / "trainer" / VIDEOS_DIR / FINAL_CLIP
    result = subprocess.run([sys.executable, "-m", "trainer.cli", "eval", str(actor), "--episodes", "1",
                             "--seed", str(args.seed), "--video", str(clip)], env=demo.env, cwd=ROOT,
                            capture_output=True, text=True)
    for line in (result.stdout + result.stderr).splitlines():
        if line.strip() and not line.startswith("usage:"):
            # Not an error of the demo's (Pendulum-v1 has no model to render): said as what it is.
            line = line.removeprefix("trainer: error: ")
            print(f"[demo] {'final actor' if result.returncode == 0 else 'no clip'}: {line}", flush=True)


def exit_checks(args, demo: Demo, ran: bool, trainer_code: int, launcher_code: int) -> bool:
    """Whether everything ran and stopped cleanly; says what did not."""
    ok = ran
    if trainer_code not in (0, 130) or (trainer_code == 130 and not demo.stop):
        print(f"[demo] trainer exit code {trainer_code}", flush=True)
        ok = False
    if launcher_code != 0:
        print(f"[demo] launcher exit code {launcher_code} (a node failed or did not stop); "
              f"see {demo.run / 'logs' / 'launcher.log'}", flush=True)
        ok = False
    return ok


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    """The options, checked: a bad one is argparse's one error line and exit status 2."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.rate is not None and not args.rate > 0:
        parser.error(f"--rate must be a positive number of steps/s, not {args.rate}")
    if args.robots is not None and args.robots < 1:
        parser.error(f"--robots must be at least 1, not {args.robots}")
    if args.robots is not None and args.namespace is not None:
        parser.error("--namespace names the one loop; --robots N's loops are /robot1 .. /robotN")
    if args.namespace is None:
        args.namespace = "/demo"
    args.env = run_env_id(args.env)
    if args.target_return is None:
        args.target_return = TARGETS.get(args.env)
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    run = prepare_run_folder(args)
    mode = f"realtime {args.rate:g} Hz" if args.rate else "lockstep"
    fleet = "" if args.robots is None else f"{args.robots} loops (/robot1 .. /robot{args.robots}): "
    print(f"[demo] {args.env}: {fleet}sim_node ({mode}) -> policy_node ({args.exploration} exploration, "
          f"sigma {args.exploration_sigma}) -> recorder -> trainer bags --watch; run folder {run}", flush=True)
    target = f"eval return >= {args.target_return}, " if args.target_return is not None else ""
    print(f"[demo] stops at {target}{args.updates} updates or {args.time_limit:.0f} s; node logs in {run / 'logs'}",
          flush=True)
    started = time.monotonic()
    demo = Demo(args, run)
    ran, trainer_code, launcher_code = demo.run_all()
    if demo.launcher is None and not ran:
        return 1  # no actor was ever exported: nothing to report
    ok = exit_checks(args, demo, ran, trainer_code, launcher_code)
    record_final_clip(args, demo)
    report(run, loops(args, run), time.monotonic() - started)
    print("[demo] all processes stopped cleanly" if ok else "[demo] FAILED", flush=True)
    if not ok:
        return 1
    return 130 if demo.stop else 0
