"""`trainer robustness ACTOR`: how a trained actor's noise-free return degrades under sensor
noise, action delay and dropped steps (ddpg_ros.perturbation says what each does), over a
grid of every combination.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
from tqdm import tqdm

from ddpg_ros.envs import env_dt, env_for_actor, make_env
from ddpg_ros.errors import OptionError
from ddpg_ros.perturbation import Perturbation, PerturbedEnv
from trainer.evaluation import episode_returns


def check_grid(env: gym.Env, noises: list[float], delays_ms: list[float], drops: list[float]) -> None:
    """OptionError for a grid the env cannot take: negative noise or delay, a drop rate outside
    [0, 1], a delay as long as the whole episode."""
    if any(not s >= 0 for s in noises):
        raise OptionError(f"--obs-noise must be >= 0, got {noises}")
    if any(not d >= 0 for d in delays_ms):
        raise OptionError(f"--action-delay-ms must be >= 0, got {delays_ms}")
    if any(not 0 <= p <= 1 for p in drops):
        raise OptionError(f"--drop-rate must be in [0, 1], got {drops}")
    longest = max(delays_ms, default=0)
    dt = env_dt(env)
    if longest > 0 and dt is None:
        raise OptionError(f"{env.spec.id} has no control period (no dt), so --action-delay-ms has no meaning there")
    limit = env.spec.max_episode_steps if env.spec else None
    if longest > 0 and limit and longest >= limit * dt * 1e3:
        raise OptionError(f"--action-delay-ms {longest:g} is not shorter than an episode of {env.spec.id} "
                         f"({limit} steps of {dt * 1e3:g} ms = {limit * dt * 1e3:g} ms)")


def nominal(env: gym.Env, policy, episodes: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(returns, each observation dimension's std) of unperturbed episodes."""
    seen: list[np.ndarray] = []

    def act(obs):
        seen.append(obs)
        return policy(obs)

    returns = episode_returns(env, act, range(seed, seed + episodes))
    return returns, np.std(np.array(seen), axis=0)


def cell_returns(env: gym.Env, policy, perturbation: Perturbation, obs_scale: np.ndarray,
                 episodes: int, seed: int) -> np.ndarray:
    """The returns of the same episode seeds as the nominal ones, perturbed (noise and drops
    drawn from `seed`: every cell sees the same random numbers). The last action, where the
    actor takes it, is composed outside the perturbation: the actor knows what it sent."""
    perturbed = env_for_actor(PerturbedEnv(env, perturbation, obs_scale, seed), policy.meta.config)
    return episode_returns(perturbed, policy, range(seed, seed + episodes))


def _summary(returns: np.ndarray) -> dict:
    return {"return_mean": float(returns.mean()), "return_std": float(returns.std())}


def run_grid(policy, actor_path, env_id: str, cells: list[Perturbation], episodes: int, seed: int,
             absolute: bool, progress: bool = True, live=None) -> dict:
    """The JSON of `trainer robustness` for `policy` (a ddpg_ros.ddpg.policy.Policy, loaded from
    `actor_path`): the nominal returns and one entry per cell; with `live` (a
    trainer.robustness_live.LiveLoop) every cell and the nominal one run through the real loop,
    and the in-process nominal returns are kept beside them for comparison."""
    env = make_env(env_id)
    returns, obs_std = nominal(env_for_actor(env, policy.meta.config), policy, episodes, seed)
    obs_std = obs_std[:policy.meta.obs_dim]  # the observation's own dimensions, not the last action's
    env.close()
    scale = np.ones_like(obs_std) if absolute else np.maximum(obs_std, 1e-8)

    def run_cell(cell: Perturbation) -> np.ndarray:
        if live is not None:
            return live.returns(cell, scale)
        cell_env = make_env(env_id)  # a fresh env per cell: the delay patches its MuJoCo stepping
        try:
            return cell_returns(cell_env, policy, cell, scale, episodes, seed)
        finally:
            cell_env.close()

    out = {"env": env_id, "actor": str(actor_path), "episodes": episodes, "seed": seed,
           "mode": "live" if live is not None else "in-process",
           "obs_noise_unit": "raw" if absolute else "nominal std"}
    if live is not None:
        out["nominal_in_process"] = _summary(returns)
        returns = run_cell(Perturbation())
    out["nominal"] = {**_summary(returns), "obs_std": obs_std.tolist()}
    out["cells"] = []
    for cell in tqdm(cells, disable=not progress, unit="cell", desc="robustness"):
        out["cells"].append({**cell.to_dict(), **_summary(run_cell(cell)), "episodes": episodes})
    if live is not None:  # steps that waited out the 5 s action timeout: the machine's, not the cell's
        out["deadline_misses"] = live.misses
    return out


def plot_grid(result: dict, png) -> None:
    """Return against delay and noise: a heatmap at the first drop rate, and one curve per noise
    level (per drop rate, dashed, where there are several)."""
    import matplotlib  # lazy: trainer gym imports this module for check_grid and draws nothing

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = result["cells"]
    noises = sorted({c["obs_noise"] for c in cells})
    delays = sorted({c["action_delay_ms"] for c in cells})
    drops = sorted({c["drop_rate"] for c in cells})
    ret = {(c["obs_noise"], c["action_delay_ms"], c["drop_rate"]): c["return_mean"] for c in cells}
    fig, (heat, curves) = plt.subplots(1, 2, figsize=(12, 4.5), dpi=110)
    grid = np.array([[ret[(n, d, drops[0])] for d in delays] for n in noises])
    image = heat.imshow(grid, origin="lower", aspect="auto", cmap="viridis")
    heat.set_xticks(range(len(delays)), [f"{d:g}" for d in delays])
    heat.set_yticks(range(len(noises)), [f"{n:g}" for n in noises])
    heat.set_xlabel("action delay (ms)")
    heat.set_ylabel(f"observation noise ({result['obs_noise_unit']})")
    heat.set_title(f"return, drop rate {drops[0]:g}")
    fig.colorbar(image, ax=heat)
    for drop, style in zip(drops, ("-", "--", ":", "-.")):
        for n in noises:
            curves.plot(delays, [ret[(n, d, drop)] for d in delays], style, marker="o",
                        label=f"noise {n:g}" + (f", drop {drop:g}" if len(drops) > 1 else ""))
    curves.axhline(result["nominal"]["return_mean"], color="grey", linewidth=0.8, label="nominal")
    curves.set_xlabel("action delay (ms)")
    curves.set_ylabel("noise-free return (mean)")
    curves.set_title(f"{result['env']}: {Path(result['actor']).name}")
    curves.grid(alpha=0.3)
    curves.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(png)
    plt.close(fig)
