"""`trainer robustness --obs-noise-absolute`: the noise S is in the observation's raw units,
where without it S is a multiple of each dimension's std over the nominal episodes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ddpg_ros.ddpg.policy import Policy
from ddpg_ros.envs import make_env
from ddpg_ros.perturbation import Perturbation
from helpers.ros_testing import make_checkpoint
from trainer.robustness import cell_returns

NOISE, EPISODES = 0.5, 2


def _cell_return(trainer, actor, out, *flags) -> tuple[float, dict]:
    done = trainer("robustness", str(actor), "--obs-noise", str(NOISE), "--episodes", str(EPISODES), "--json",
                   str(out), "--plot", str(out.with_suffix(".png")), "--no-progress", *flags)
    assert done.returncode == 0, done.stderr
    result = json.loads(out.read_text())
    (cell,) = result["cells"]
    return cell["return_mean"], result


def _returns_with_scale(actor, scale) -> float:
    env = make_env("Pendulum-v1")
    try:
        return float(cell_returns(env, Policy.load(actor), Perturbation(obs_noise=NOISE), scale, EPISODES, 0).mean())
    finally:
        env.close()


def test_obs_noise_absolute_draws_the_noise_in_raw_units(tmp_path, trainer):
    actor = make_checkpoint(tmp_path / "actor.safetensors", "Pendulum-v1")
    absolute, absolute_json = _cell_return(trainer, actor, tmp_path / "absolute.json", "--obs-noise-absolute")
    relative, relative_json = _cell_return(trainer, actor, tmp_path / "relative.json")
    assert (absolute_json["obs_noise_unit"], relative_json["obs_noise_unit"]) == ("raw", "nominal std")
    obs_std = np.array(relative_json["nominal"]["obs_std"])
    assert not np.allclose(obs_std, 1.0, atol=0.05)  # else both units would be the same noise
    assert absolute == pytest.approx(_returns_with_scale(actor, np.ones(3)), abs=1e-6)
    assert relative == pytest.approx(_returns_with_scale(actor, obs_std), abs=1e-4)
    assert absolute != pytest.approx(relative, abs=1e-3)
