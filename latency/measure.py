"""The two measurements, each in child processes of its own: the transport floor and the loop."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ddpg_ros.processes import Children
from ddpg_ros.ros.launch_description import NodeSpec, apply_overrides, command
from latency.report import summary_ms

# The recorder first and the policy before the sim: the sim waits for a policy and, with
# --record, for the recorder to say it has matched both publishers.
START_ORDER = {"recorder": 0, "policy_node": 1, "sim_node": 2}


class RunError(RuntimeError):
    """A part of the measurement that did not run; the message says which and why."""


def make_actor(path: Path, env_id: str) -> Path:
    """An untrained actor of the modern preset (256-256) for `env_id`: the compute of a trained one."""
    import torch

    from ddpg_ros.ddpg.checkpoint import PolicyMeta, save_policy
    from ddpg_ros.ddpg.config import make_config
    from ddpg_ros.envs import make_env
    from ddpg_ros.ddpg.networks import Actor

    env = make_env(env_id)
    try:
        obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
        low, high = env.action_space.low.tolist(), env.action_space.high.tolist()
    finally:
        env.close()
    cfg = make_config("modern")
    torch.manual_seed(0)
    save_policy(path, Actor(obs_dim, act_dim, cfg.network), PolicyMeta(env_id, obs_dim, act_dim, low, high, cfg))
    return path


def write_interface(work: Path, env_id: str) -> Path:
    """The env's interface file (joint_states in, forward_command_controller out) in `work`."""
    from ddpg_ros.atomic import atomic_write_text
    from ddpg_ros.interface.for_env import interface_for_env
    from ddpg_ros.interface.file import dump_interface

    path = work / "interface.yaml"
    atomic_write_text(path, dump_interface(interface_for_env(env_id)))
    return path


def measure_floor(args, env: dict, work: Path, obs_dim: int, act_dim: int) -> dict:
    out = work / "floor.json"
    kids = Children(env, work)
    floor = [sys.executable, "-m", "latency.transport_floor"]
    try:
        kids.start("floor_echo", [*floor, "echo", "--act-dim", str(act_dim)])
        ping = kids.start("floor_ping", [*floor, "ping", "--rate", str(args.rate), "--steps", str(args.floor_steps),
                                         "--obs-dim", str(obs_dim), "--out", str(out)])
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
    return {"summary": summary_ms(samples, data["lost"]), "samples": samples, "raw": data}


def loop_specs(args, work: Path, checkpoint: Path) -> list[NodeSpec]:
    """The loop's nodes, with the files they report into under `work` (old ones removed)."""
    for f in ("sim.json", "policy.json", "recorder.json", "loop_latency.npy"):
        (work / f).unlink(missing_ok=True)
    interface = getattr(args, "interface_file", None)
    specs = [
        NodeSpec("policy_node", "policy_node", parameters={"checkpoint": str(checkpoint),
                                                           "stats_file": str(work / "policy.json"),
                                                           **({"interface": str(interface)} if interface else {})}),
        NodeSpec("sim_node", "sim_node", parameters={
            "env_id": args.env, "interface": "ros2_control" if interface else "ddpg_ros", "mode": "realtime", "rate_hz": float(args.rate), "max_steps": args.steps,
            "stats_file": str(work / "sim.json"), "latency_file": str(work / "loop_latency.npy"),
            "stats_window": max(20000, args.steps + 1000), "wait_for_recorder": bool(args.record)}),
    ]
    if args.record:
        if (work / "bag").exists():
            shutil.rmtree(work / "bag")
        specs.append(NodeSpec("recorder", "recorder", parameters={"output": str(work / "bag"),
                                                                  "stats_file": str(work / "recorder.json")}))
    apply_overrides(specs, args.set, None)
    return sorted(specs, key=lambda s: START_ORDER[s.name])


def _wait_for_sim(kids: Children, procs: dict[str, subprocess.Popen], budget_s: float, steps: int) -> None:
    """Until sim_node exits after its max_steps; RunError if another node dies first or time runs out."""
    end = time.monotonic() + budget_s
    while procs["sim_node"].poll() is None:
        for name, proc in procs.items():
            if name != "sim_node" and proc.poll() is not None:
                raise RunError(f"{name} exited ({proc.returncode}) during the run:\n{kids.log_tail(name)}")
        if time.monotonic() > end:
            raise RunError(f"sim_node did not finish {steps} steps in {budget_s:.0f} s:\n{kids.log_tail('sim_node')}")
        time.sleep(0.1)
    time.sleep(0.3)  # the last messages reach the recorder


def measure_loop(args, env: dict, work: Path, checkpoint: Path) -> dict:
    kids = Children(env, work)
    with tempfile.TemporaryDirectory(prefix="ddpg_ros_latency_") as params_dir:
        try:
            procs = {spec.name: kids.start(spec.name, command(spec, Path(params_dir)))
                     for spec in loop_specs(args, work, checkpoint)}
            _wait_for_sim(kids, procs, args.steps / args.rate * 2 + 180, args.steps)
        finally:
            codes = kids.stop()
    for name, code in codes.items():
        if code != 0:
            raise RunError(f"{name} exited with {code}:\n{kids.log_tail(name)}")
    return _loop_results(args, work)


def _read_json(path: Path) -> dict:
    return json.loads(path.read_text()) if path.exists() else {}


def _loop_results(args, work: Path) -> dict:
    sim_stats = json.loads((work / "sim.json").read_text())
    scheduling = next((line.split("]: ", 1)[-1] for line in (work / "sim_node.log").read_text().splitlines()
                       if "scheduling:" in line), "")
    samples = np.load(work / "loop_latency.npy")
    out = {"summary": summary_ms(samples, sim_stats["deadline_misses"]), "samples": samples,
           "sim": sim_stats, "policy": _read_json(work / "policy.json"), "scheduling": scheduling}
    if args.record:
        out["recorder"] = _read_json(work / "recorder.json")
        out["bag"] = str(work / "bag")
    return out
