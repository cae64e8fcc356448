"""`trainer robustness ACTOR`: how a trained actor's noise-free return degrades under sensor
noise, action delay and dropped steps (ddpg_ros.perturbation says what each does), and on
dynamics it never trained on: the whole model's masses, friction and motor strength scaled
(ddpg_ros.randomization's ModelScale).

The grid: every combination of noise, delay and drop on the nominal model (today's 2-D noise x
delay grid, per drop rate), and each scale axis crossed with delay, at the smallest noise and drop
and the other scales 1, so that each new axis is one more heatmap beside the first and 3 factors
of 5 add 3 x 5 x delays cells, not 5**3 times them; `--full-product` runs every combination of
all six axes instead.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
from tqdm import tqdm

from ddpg_ros.envs import env_dt, env_for_actor, make_env
from ddpg_ros.errors import OptionError
from ddpg_ros.perturbation import Perturbation, PerturbedEnv
from ddpg_ros.randomization import (MAX_SCALE, NOMINAL, SCALE_KEYS, SCALE_NAMES, ModelScale, RandomizedEnv,
                                    RandomizeError)
from trainer.evaluation import episode_returns

SCALE_OPTIONS = {"mass": "--mass-scale", "friction": "--friction-scale", "actuator_gain": "--gain-scale"}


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


def check_scales(env: gym.Env, scales: dict[str, list[float]]) -> None:
    """OptionError for a factor at or below 0, above randomize's largest (100) or not finite, for
    a scale of an env without a MuJoCo model, or of actuators no one factor scales (muscles)."""
    for key, values in scales.items():
        if any(not 0 < s <= MAX_SCALE for s in values):  # NaN fails this too
            raise OptionError(f"{SCALE_OPTIONS[key]} must be finite, > 0 and at most {MAX_SCALE:g}, got {values}")
    every_key = ModelScale(**{key: next((s for s in values if s != 1.0), 1.0) for key, values in scales.items()})
    try:
        RandomizedEnv(env, None, scale=every_key).restore()
    except RandomizeError as exc:  # said with sim_node's parameter name: the option's here
        name, _, rest = str(exc).partition(": ")
        option = {SCALE_NAMES[key]: option for key, option in SCALE_OPTIONS.items()}.get(name, name)
        raise OptionError(f"{option}: {rest}") from None


@dataclass(frozen=True)
class Cell:
    """One cell of the grid: the loop's perturbation, the model's scale."""
    perturbation: Perturbation = Perturbation()
    scale: ModelScale = NOMINAL


def make_cells(noises: list[float], delays_ms: list[float], drops: list[float],
               scales: dict[str, list[float]] | None = None, full_product: bool = False) -> list[Cell]:
    """The grid's cells in order: noise x delay x drop on the nominal model (today's grid, in its
    order), then each scale axis (a key of SCALE_KEYS; [1.0] is none) x delay at the smallest
    noise and drop; with `full_product`, every combination of the six, noise outermost."""
    axes = {key: values for key, values in (scales or {}).items() if values != [1.0]}
    if full_product:
        lists = [axes.get(key, [1.0]) for key in SCALE_KEYS]
        return [Cell(Perturbation(n, d, p), ModelScale(*s))
                for n, d, p, *s in itertools.product(noises, delays_ms, drops, *lists)]
    cells = [Cell(Perturbation(n, d, p)) for n, d, p in itertools.product(noises, delays_ms, drops)]
    crossed = [Cell(Perturbation(min(noises), d, min(drops)), ModelScale(**{key: s}))
               for key, values in axes.items() for s in values for d in delays_ms]
    seen = set(cells)  # a scale of 1 at the smallest noise and drop is a cell of the first part
    return cells + [c for c in dict.fromkeys(crossed) if c not in seen]


def nominal(env: gym.Env, policy, episodes: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(returns, each observation dimension's std) of unperturbed episodes."""
    seen: list[np.ndarray] = []

    def act(obs):
        seen.append(obs)
        return policy(obs)

    returns = episode_returns(env, act, range(seed, seed + episodes))
    return returns, np.std(np.array(seen), axis=0)


def cell_returns(env: gym.Env, policy, perturbation: Perturbation, obs_scale: np.ndarray,
                 episodes: int, seed: int, model_scale: ModelScale = NOMINAL) -> np.ndarray:
    """The returns of the same episode seeds as the nominal ones, perturbed (noise and drops
    drawn from `seed`: every cell sees the same random numbers) on `env`'s model times
    `model_scale`, which is nominal again afterwards. The last action, where the actor takes
    it, is composed outside the perturbation: the actor knows what it sent."""
    scaled = RandomizedEnv(env, None, scale=model_scale) if model_scale.physics else env
    perturbed = env_for_actor(PerturbedEnv(scaled, perturbation, obs_scale, seed), policy.meta.config)
    try:
        return episode_returns(perturbed, policy, range(seed, seed + episodes))
    finally:
        if scaled is not env:
            scaled.restore()


def _summary(returns: np.ndarray) -> dict:
    return {"return_mean": float(returns.mean()), "return_std": float(returns.std())}


def run_grid(policy, actor_path, env_id: str, cells: list[Cell], episodes: int, seed: int,
             absolute: bool, progress: bool = True, live=None, scale_grid: str | None = None) -> dict:
    """The JSON of `trainer robustness` for `policy` (a ddpg_ros.ddpg.policy.Policy, loaded from
    `actor_path`): the nominal returns and one entry per cell; with `live` (a
    trainer.robustness_live.LiveLoop) every cell and the nominal one run through the real loop,
    and the in-process nominal returns are kept beside them for comparison. Where a cell scales
    the model, every cell says its mass_scale, friction_scale and gain_scale, and `scale_grid`
    (how the cells cross the axes) is kept."""
    env = make_env(env_id)
    returns, obs_std = nominal(env_for_actor(env, policy.meta.config), policy, episodes, seed)
    obs_std = obs_std[:policy.meta.obs_dim]  # the observation's own dimensions, not the last action's
    env.close()
    scale = np.ones_like(obs_std) if absolute else np.maximum(obs_std, 1e-8)

    def run_cell(cell: Cell) -> np.ndarray:
        if live is not None:
            return live.returns(cell.perturbation, scale, cell.scale)
        cell_env = make_env(env_id)  # a fresh env per cell: the delay patches its MuJoCo stepping
        try:
            return cell_returns(cell_env, policy, cell.perturbation, scale, episodes, seed, cell.scale)
        finally:
            cell_env.close()

    scaled = any(cell.scale != NOMINAL for cell in cells)
    out = {"env": env_id, "actor": str(actor_path), "episodes": episodes, "seed": seed,
           "mode": "live" if live is not None else "in-process",
           "obs_noise_unit": "raw" if absolute else "nominal std", **({"scale_grid": scale_grid} if scaled else {})}
    if live is not None:
        out["nominal_in_process"] = _summary(returns)
        returns = run_cell(Cell())
    out["nominal"] = {**_summary(returns), "obs_std": obs_std.tolist()}
    out["cells"] = []
    for cell in tqdm(cells, disable=not progress, unit="cell", desc="robustness"):
        said = {**cell.perturbation.to_dict(), **(cell.scale.to_dict() if scaled else {})}
        out["cells"].append({**said, **_summary(run_cell(cell)), "episodes": episodes})
    if live is not None:  # steps that waited out the 5 s action timeout: the machine's, not the cell's
        out["deadline_misses"] = live.misses
    return out


AXES = ("obs_noise", "action_delay_ms", "drop_rate", "mass_scale", "friction_scale", "gain_scale")
SCALE_LABELS = {"mass_scale": "mass and inertia", "friction_scale": "sliding friction", "gain_scale": "actuator gain"}


def _cell_key(cell: dict) -> tuple:
    """A cell's place on the six axes (a grid without scales is at 1 on theirs)."""
    return tuple(cell.get(axis, 1.0) for axis in AXES)


def plot_grid(result: dict, png) -> None:
    """Return against delay and noise: a heatmap at the first drop rate, and one curve per noise
    level (per drop rate, dashed, where there are several); below it, a row per scale axis: the
    heatmap of return over that scale and delay, and one curve per factor. A row is a slice of
    the grid at the smallest noise and drop and at 1 on the other scales (where 1 is not on a
    scale axis of the full product: its first factor); its title says where."""
    import matplotlib  # lazy: trainer gym imports this module for check_grid and draws nothing

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ret = {_cell_key(c): c["return_mean"] for c in result["cells"]}
    values = {axis: sorted({key[i] for key in ret}) for i, axis in enumerate(AXES)}
    at = {axis: (1.0 if 1.0 in got else got[0]) if axis in SCALE_LABELS else got[0] for axis, got in values.items()}
    rows = [axis for axis in SCALE_LABELS if values[axis] != [1.0]]
    fig, panels = plt.subplots(1 + len(rows), 2, figsize=(12, 4.5 * (1 + len(rows))), dpi=110, squeeze=False)
    _noise_row(fig, panels[0], result, ret, values, at)
    for (heat, curves), axis in zip(panels[1:], rows):
        delays, factors = values["action_delay_ms"], values[axis]
        here = {a: v for a, v in at.items() if a not in (axis, "action_delay_ms")}
        grid = np.array([[ret.get(_at(here, **{axis: f, "action_delay_ms": d}), np.nan) for d in delays]
                         for f in factors])
        where = ", ".join(f"{a.replace('_scale', '')} x{v:g}" for a, v in here.items() if a in SCALE_LABELS and v != 1)
        title = (f"return, noise {at['obs_noise']:g}, drop {at['drop_rate']:g}" + (f", {where}" if where else ""))
        _heatmap(fig, heat, grid, delays, factors, f"{SCALE_LABELS[axis]} (x nominal)", title)
        for f, row in zip(factors, grid):
            curves.plot(delays, row, marker="o", label=f"{SCALE_LABELS[axis]} x{f:g}")
        _finish_curves(curves, result)
    fig.tight_layout()
    fig.savefig(png)
    plt.close(fig)


def _at(fixed: dict, **changes) -> tuple:
    return tuple({**fixed, **changes}[axis] for axis in AXES)


def _noise_row(fig, panels, result: dict, ret: dict, values: dict, at: dict) -> None:
    """The first row, as the grid without scales draws it (at the scales' `at`)."""
    heat, curves = panels
    noises, delays, drops = values["obs_noise"], values["action_delay_ms"], values["drop_rate"]
    fixed = {a: at[a] for a in SCALE_LABELS}
    grid = np.array([[ret.get(_at(fixed, obs_noise=n, action_delay_ms=d, drop_rate=drops[0]), np.nan)
                      for d in delays] for n in noises])
    _heatmap(fig, heat, grid, delays, noises, f"observation noise ({result['obs_noise_unit']})",
             f"return, drop rate {drops[0]:g}")
    for drop, style in zip(drops, ("-", "--", ":", "-.")):
        for n in noises:
            curves.plot(delays, [ret.get(_at(fixed, obs_noise=n, action_delay_ms=d, drop_rate=drop), np.nan)
                                 for d in delays], style, marker="o",
                        label=f"noise {n:g}" + (f", drop {drop:g}" if len(drops) > 1 else ""))
    _finish_curves(curves, result)


def _heatmap(fig, heat, grid: np.ndarray, delays: list, ys: list, ylabel: str, title: str) -> None:
    image = heat.imshow(grid, origin="lower", aspect="auto", cmap="viridis")
    heat.set_xticks(range(len(delays)), [f"{d:g}" for d in delays])
    heat.set_yticks(range(len(ys)), [f"{y:g}" for y in ys])
    heat.set_xlabel("action delay (ms)")
    heat.set_ylabel(ylabel)
    heat.set_title(title)
    fig.colorbar(image, ax=heat)


def _finish_curves(curves, result: dict) -> None:
    curves.axhline(result["nominal"]["return_mean"], color="grey", linewidth=0.8, label="nominal")
    curves.set_xlabel("action delay (ms)")
    curves.set_ylabel("noise-free return (mean)")
    curves.set_title(f"{result['env']}: {Path(result['actor']).name}")
    curves.grid(alpha=0.3)
    curves.legend(fontsize="small")
