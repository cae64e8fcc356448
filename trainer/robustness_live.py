"""`trainer robustness --live`: each cell through the real loop instead of in-process.

sim_node (lockstep, with the cell as its obs_noise, inject_delay_ms and drop_rate parameters,
and its model's as mass_scale, friction_scale and gain_scale)
and policy_node (the actor, noise-free) run as processes in a ROS domain of their own, on this
host only; a cell's returns are the episode returns sim_node reports, of the same episode seeds
as in-process (seed_every_episode), so the nominal live cell differs from the in-process one
only by what the loop adds (float32 messages). Lockstep, so that a cell
measures the perturbation and not this machine's load: the delay is in the physics, as
in-process, and a step waits for its answer (action_timeout 5 s: a miss would be the
machine's, and is reported).
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from ddpg_ros.errors import OptionError, UserInputError
from ddpg_ros.perturbation import Perturbation
from ddpg_ros.processes import Children
from ddpg_ros.randomization import NOMINAL, ModelScale
from ddpg_ros.ros.discovery import default_domain, localhost_by_default
from ddpg_ros.ros.launch_description import NodeSpec, command

MAX_EPISODES = 100  # sim_node's statistics keep the last 100 episode returns
ACTION_TIMEOUT_S = 5.0


class LiveRunError(UserInputError):
    """A node of a live cell failed; the message holds its log's tail."""


def loop_specs(actor: Path, env_id: str, seed: int, episodes: int, cell: Perturbation, obs_scale: np.ndarray,
               stats: Path, model_scale: ModelScale = NOMINAL) -> list[NodeSpec]:
    """policy_node (the actor, noise-free) and sim_node (lockstep, episode k reset with seed + k
    as trainer eval resets it, `cell`'s perturbation, its model times `model_scale`), which stops
    after `episodes` episodes and writes its statistics, the episode returns among them, to `stats`."""
    return [
        NodeSpec("policy_node", "policy_node", parameters={"checkpoint": str(actor), "exploration": "none"}),
        NodeSpec("sim_node", "sim_node", parameters={
            "env_id": env_id, "seed": seed, "seed_every_episode": True, "mode": "lockstep",
            "action_timeout": ACTION_TIMEOUT_S, "max_episodes": episodes, "obs_noise": float(cell.obs_noise),
            "obs_noise_scale": [float(s) for s in obs_scale], "inject_delay_ms": float(cell.action_delay_ms),
            "drop_rate": float(cell.drop_rate), "publish_joint_states": False, "stats_file": str(stats),
            **{name: float(factor) for name, factor in model_scale.to_dict().items()}}),
    ]


class LiveLoop:
    """Runs cells of the grid through sim_node + policy_node, logging into `work`/cell_N."""

    def __init__(self, actor: Path, env_id: str, episodes: int, seed: int, work: Path, episode_steps: int):
        if episodes > MAX_EPISODES:
            raise OptionError(f"--live runs at most {MAX_EPISODES} --episodes per cell, got {episodes}")
        self.actor, self.env_id, self.episodes, self.seed = Path(actor).resolve(), env_id, episodes, seed
        self.work, self.cells_run = Path(work), 0
        self.budget_s = 120 + episodes * episode_steps * 0.05  # 50 ms a step: a policy at 20 Hz, at the worst
        self.environ = {**os.environ, "ROS_DOMAIN_ID": str(default_domain()), "PYTHONUNBUFFERED": "1"}
        localhost_by_default(self.environ)
        self.misses = 0

    def returns(self, cell: Perturbation, obs_scale: np.ndarray, model_scale: ModelScale = NOMINAL) -> np.ndarray:
        """The episode returns of one cell in the live loop (on its model times `model_scale`)."""
        self.cells_run += 1
        logs = self.work / f"cell_{self.cells_run}"
        logs.mkdir(parents=True, exist_ok=True)
        stats = logs / "sim.json"
        kids = Children(self.environ, logs)
        with tempfile.TemporaryDirectory(prefix="ddpg_ros_robustness_") as params_dir:
            try:
                procs = {s.name: kids.start(s.name, command(s, Path(params_dir)))
                         for s in loop_specs(self.actor, self.env_id, self.seed, self.episodes, cell,
                                             obs_scale, stats, model_scale)}
                self._wait_for_sim(kids, procs)
            finally:
                codes = kids.stop()
        if codes["sim_node"] != 0 or not stats.exists():
            raise LiveRunError(f"sim_node exited with {codes['sim_node']}:\n{kids.log_tail('sim_node')}")
        sim = json.loads(stats.read_text())
        self.misses += sim["deadline_misses"]
        return np.asarray(sim["episode_returns"][-self.episodes:], dtype=np.float64)

    def _wait_for_sim(self, kids: Children, procs: dict) -> None:
        end = time.monotonic() + self.budget_s
        while procs["sim_node"].poll() is None:
            if procs["policy_node"].poll() is not None:
                raise LiveRunError(f"policy_node exited ({procs['policy_node'].returncode}):\n"
                                   f"{kids.log_tail('policy_node')}")
            if time.monotonic() > end:
                raise LiveRunError(f"sim_node did not finish {self.episodes} episodes in {self.budget_s:.0f} s:\n"
                                   f"{kids.log_tail('sim_node')}")
            time.sleep(0.1)
