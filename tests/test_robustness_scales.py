"""`trainer robustness --mass-scale/--friction-scale/--gain-scale` (issue 36, deliverable 2): each
factor is applied to the whole model (the return of the same seeds differs at x2 from x1, and x1
is the run without the option), the model is nominal to the byte afterwards, in-process and
through sim_node (--live, and a live parameter set back to 1), the grid's cells and plot, and
bad factors refused in one line."""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest

from ddpg_ros.ddpg.policy import Policy
from ddpg_ros.envs import make_env
from ddpg_ros.perturbation import Perturbation
from ddpg_ros.randomization import (NOMINAL, ModelRandomizer, ModelScale, RandomizedEnv, RandomizeError,
                                    parse_randomize)
from helpers.models import model_bytes
from helpers.ros_testing import ROOT, live_and_in_process_grids, make_checkpoint, read_json
from trainer.robustness import Cell, cell_returns, make_cells

TASK = ROOT / "examples" / "cart_pole" / "task.yaml"


def grid(trainer, actor: Path, out: Path, *args: str) -> dict:
    done = trainer("robustness", str(actor), *args, "--episodes", "1", "--json", str(out),
                   "--plot", str(out.with_suffix(".png")), "--no-progress")
    assert done.returncode == 0, done.stderr
    return json.loads(out.read_text())


def test_each_scale_changes_the_return_and_a_factor_of_1_is_no_option(tmp_path, trainer):
    """HalfCheetah-v5 (its feet on the floor, so friction acts): the same seed's return at mass
    x2, friction x0.5 and gain x1.5 each differs from the nominal cell's, which is the return
    without the options to the bit; the cells carry their factors, the plot a row per axis."""
    actor = make_checkpoint(tmp_path / "actor.safetensors", "HalfCheetah-v5")
    plain = grid(trainer, actor, tmp_path / "plain.json")
    scaled = grid(trainer, actor, tmp_path / "scaled.json", "--mass-scale", "1", "2", "--friction-scale", "0.5",
                  "--gain-scale", "1.5")
    assert "scale_grid" not in plain and set(plain["cells"][0]) == {
        "obs_noise", "action_delay_ms", "drop_rate", "return_mean", "return_std", "episodes"}
    assert scaled["scale_grid"] == "each scale x delay"
    by_scale = {(c["mass_scale"], c["friction_scale"], c["gain_scale"]): c["return_mean"] for c in scaled["cells"]}
    assert list(by_scale) == [(1.0, 1.0, 1.0), (2.0, 1.0, 1.0), (1.0, 0.5, 1.0), (1.0, 1.0, 1.5)]
    nominal = by_scale[1.0, 1.0, 1.0]
    assert nominal == plain["cells"][0]["return_mean"] == plain["nominal"]["return_mean"] == scaled["nominal"][
        "return_mean"]
    for factors, got in by_scale.items():
        if factors != (1.0, 1.0, 1.0):
            assert abs(got - nominal) > 1e-3, (factors, got, nominal)
    assert (tmp_path / "scaled.png").read_bytes()[:4] == b"\x89PNG"


def test_the_grid_crosses_each_scale_with_delay_or_takes_the_full_product():
    cells = make_cells([0.0, 0.1], [0.0, 20.0], [0.0], {"mass": [0.5, 1.0, 2.0], "friction": [1.0],
                                                        "actuator_gain": [0.7]})
    base = [Cell(Perturbation(n, d, 0.0)) for n in (0.0, 0.1) for d in (0.0, 20.0)]
    assert cells[:4] == base  # today's grid first, in its order
    assert cells[4:] == [Cell(Perturbation(0.0, d, 0.0), ModelScale(**{k: f}))
                         for k, f in (("mass", 0.5), ("mass", 2.0), ("actuator_gain", 0.7)) for d in (0.0, 20.0)]
    assert make_cells([0.0], [0.0, 20.0], [0.0, 0.5]) == make_cells([0.0], [0.0, 20.0], [0.0, 0.5], {}, True)
    full = make_cells([0.0, 0.1], [0.0], [0.0], {"mass": [0.5, 2.0], "actuator_gain": [0.7, 1.3]}, True)
    assert len(full) == 2 * 2 * 2 and full[0] == Cell(Perturbation(), ModelScale(mass=0.5, actuator_gain=0.7))


def test_a_scale_is_undone_after_the_cell_and_multiplies_a_draw(tmp_path):
    """cell_returns leaves the env's model nominal to the byte; RandomizedEnv.set_scale writes the
    whole model times the factor on top of the episode's draw, and back to 1 the draw alone."""
    env = make_env("HalfCheetah-v5")
    fresh = model_bytes(env.unwrapped.model)
    policy = Policy.load(make_checkpoint(tmp_path / "actor.safetensors", "HalfCheetah-v5"))
    nominal = cell_returns(env, policy, Perturbation(), np.ones(17), 1, 0)
    heavy = cell_returns(env, policy, Perturbation(), np.ones(17), 1, 0, ModelScale(mass=2.0))
    assert heavy[0] != nominal[0] and model_bytes(env.unwrapped.model) == fresh
    assert cell_returns(env, policy, Perturbation(), np.ones(17), 1, 0)[0] == nominal[0]

    section = parse_randomize({"mass": {"bodies": "all", "scale": [0.7, 1.3]}})
    randomized = RandomizedEnv(make_env(str(TASK)), section, 0)
    model = randomized.unwrapped.model
    nominal_mass, nominal_friction = model.body_mass.copy(), model.geom_friction[:, 0].copy()
    randomized.reset(seed=4)
    drawn = model.body_mass.copy()
    assert not np.array_equal(drawn, nominal_mass)
    randomized.set_scale(ModelScale(mass=2.0, friction=0.5))
    np.testing.assert_array_equal(model.body_mass, drawn * 2.0)
    np.testing.assert_array_equal(model.geom_friction[:, 0], nominal_friction * 0.5)
    assert model.body_subtreemass[0] == pytest.approx(drawn.sum() * 2.0)  # mj_setConst ran
    randomized.set_scale(NOMINAL)
    np.testing.assert_array_equal(model.body_mass, drawn)
    randomized.close()
    assert model_bytes(model) == model_bytes(make_env(str(TASK)).unwrapped.model)


def test_a_gain_scale_of_an_actuator_no_factor_scales_is_refused_and_writes_nothing():
    model = mujoco.MjModel.from_xml_string("""<mujoco><worldbody><body><joint name="j" type="slide"/>
      <geom size="0.1" mass="1"/></body></worldbody>
      <actuator><motor joint="j"/><general joint="j" gaintype="user"/></actuator></mujoco>""")
    before = model_bytes(model)
    randomizer = ModelRandomizer(model, None)
    with pytest.raises(RandomizeError, match=r"^gain_scale: '#1' has a muscle or user gain or bias"):
        randomizer.apply(None, ModelScale(mass=2.0, actuator_gain=1.5))
    assert model_bytes(model) == before


@pytest.mark.parametrize("args, message", [
    (["--mass-scale", "0"], "--mass-scale must be finite, > 0 and at most 100, got [0.0]"),
    (["--friction-scale", "1", "-0.5"], "--friction-scale must be finite, > 0 and at most 100, got [1.0, -0.5]"),
    (["--gain-scale", "nan"], "--gain-scale must be finite, > 0 and at most 100, got [nan]"),
    (["--mass-scale", "inf"], "--mass-scale must be finite, > 0 and at most 100, got [inf]"),
    (["--gain-scale", "1000"], "--gain-scale must be finite, > 0 and at most 100"),
    (["--mass-scale", "x"], "argument --mass-scale: invalid float value: 'x'"),
    (["--env", "Pendulum-v1", "--mass-scale", "2"], "--mass-scale: Pendulum-v1 is not a MuJoCo env: it has no model "
                                                    "to scale"),
])
def test_bad_scales_are_refused_in_one_line(tmp_path, trainer, args, message):
    actor = make_checkpoint(tmp_path / "actor.safetensors", "Pendulum-v1" if "Pendulum-v1" in args else
                            "HalfCheetah-v5")
    result = trainer("robustness", str(actor), *args, "--json", str(tmp_path / "r.json"), "--no-progress")
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and message in lines[-1], result.stderr
    assert len(lines) == 1 or lines[0].startswith("usage:"), result.stderr  # argparse's own refusal: its usage first
    assert "Traceback" not in result.stderr and not (tmp_path / "r.json").exists()


def test_live_cells_scale_sim_nodes_model_as_in_process(tmp_path, trainer):
    """--live --mass-scale 2 on the cart-pole task: sim_node's cells are the in-process ones to
    float32 rounding, the scaled one differs from the nominal, and its sim_node says the scale."""
    actor = make_checkpoint(tmp_path / "actor.safetensors", str(TASK))
    live, in_process = live_and_in_process_grids(trainer, actor, tmp_path, "--mass-scale", "2", "--episodes", "2")
    assert live["mode"] == "live" and [c["mass_scale"] for c in live["cells"]] == [1.0, 2.0]
    assert live["deadline_misses"] == 0
    for got, expected in zip(live["cells"], in_process["cells"], strict=True):
        assert got["return_mean"] == pytest.approx(expected["return_mean"], rel=1e-3), (got, expected)
    assert abs(live["cells"][1]["return_mean"] - live["cells"][0]["return_mean"]) > 1e-3
    sims = [read_json(tmp_path / "logs" / f"cell_{n}" / "sim.json") for n in (1, 2, 3)]
    assert [s["model_scale"]["mass_scale"] for s in sims] == [1.0, 1.0, 2.0]
    assert all(s["randomize"] is None and s["episodes"] == 2 for s in sims)
