"""A task file's `randomize:` section and `trainer gym --randomize` (issue 36, deliverable 1), on
real MuJoCo models: each key changes the physics an episode runs on, the same seed gives the same
draws, the nominal model comes back to the byte, the section absent changes nothing, bad sections
are one line and exit 2, and check-task, trainer gym (summary.json, the actor's metadata) and
sim_node's `randomize` carry it."""

from __future__ import annotations

import csv
import json
import re
import shutil
from pathlib import Path

import mujoco
import numpy as np
import pytest
import yaml

from ddpg_ros.ddpg.checkpoint import load_policy, load_training
from ddpg_ros.envs import make_env
from ddpg_ros.perturbation import Perturbation, PerturbedEnv
from ddpg_ros.randomization import (Draw, ModelRandomizer, RandomizedEnv, Randomization, parse_randomize,
                                    randomization_of, randomized_env_of, resolve)
from ddpg_ros.task.task_file import read_randomize_file, read_task_file
from helpers.models import model_bytes
from sim_node.parameters import SimParameters
from sim_node.sim_env import make_sim_env
from trainer.cli import main as trainer_main

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "cart_pole"
SECTION = {
    "mass": {"bodies": "all", "scale": [0.7, 1.3]},
    "friction": {"geoms": "all", "scale": [0.5, 1.5]},
    "damping": {"joints": "all", "scale": [0.8, 1.2]},
    "actuator_gain": {"actuators": "all", "scale": [0.8, 1.2]},
    "action_delay": [0.0, 0.02],
    "observation_noise": 0.01,
}
# Each key alone, on HalfCheetah-v5: its feet touch the floor, so friction acts too.
ONE_KEY = {key: {key: value} for key, value in SECTION.items()}


def episode(env, seed: int | None, steps: int = 60) -> np.ndarray:
    """The observations of one episode under the same open-loop actions, whatever the env."""
    obs, _ = env.reset(seed=seed)
    seen = [obs]
    for k in range(steps):
        seen.append(env.step(np.full(env.action_space.shape, 0.8 * np.sin(0.3 * k)))[0])
    return np.array(seen)


def randomized(env_id: str, section: dict, seed: int = 0):
    """`env_id` as trainer gym's exploring env is made with `section`: RandomizedEnv under PerturbedEnv."""
    env = RandomizedEnv(make_env(env_id), parse_randomize(section), seed)
    return PerturbedEnv(env, Perturbation(), np.ones(env.observation_space.shape), seed)


@pytest.mark.parametrize("key", list(ONE_KEY))
def test_each_key_changes_the_episode_and_the_same_seed_repeats_it(key):
    """Fails when a draw is not applied: the same actions then give the nominal trajectory."""
    env, nominal = randomized("HalfCheetah-v5", ONE_KEY[key]), make_env("HalfCheetah-v5")
    first, other, again = episode(env, 1), episode(env, 2), episode(env, 1)
    plain = episode(nominal, 1)
    np.testing.assert_array_equal(first, again)                  # the same seed, the same draws
    if key != "observation_noise":
        np.testing.assert_array_equal(first[0], plain[0])        # the reset state is the seed's, randomised or not
    assert np.abs(first[1:] - plain[1:]).max() > 1e-3, key       # the draw was applied
    assert np.abs(first[1:] - other[1:]).max() > 1e-3, key       # and another seed draws another
    env.close()


def test_unseeded_resets_go_on_drawing_and_repeat_from_the_same_first_seed(tmp_path):
    """sim_node and trainer gym seed the first reset only. With no reset noise every nominal
    episode is the same one; randomised, each differs from the others, and a run from the same
    first seed draws them again in the same order."""
    task = task_with(tmp_path / "task", None)
    data = yaml.safe_load(task.read_text())
    data.pop("reset")  # every episode starts at qpos0, qvel0
    task.write_text(yaml.safe_dump(data))

    def three(env):
        return [episode(env, 5 if i == 0 else None, 40) for i in range(3)]

    nominal = three(make_env(str(task)))
    runs = [three(randomized(str(task), {"mass": MASS, "actuator_gain": SECTION["actuator_gain"]}, seed=5))
            for _ in range(2)]
    np.testing.assert_array_equal(nominal[0], nominal[1])
    np.testing.assert_array_equal(nominal[0], nominal[2])
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a, b)
    first, second, third = runs[0]
    assert min(np.abs(first - second).max(), np.abs(second - third).max(), np.abs(first - third).max()) > 1e-3


def test_the_nominal_model_comes_back_to_the_byte():
    env = randomized("HalfCheetah-v5", SECTION)
    model = env.unwrapped.model
    nominal = model_bytes(model)
    assert nominal == model_bytes(make_env("HalfCheetah-v5").unwrapped.model)
    episode(env, 3)
    assert model_bytes(model) != nominal
    env.env.restore()
    assert model_bytes(model) == nominal
    episode(env, 4)
    env.close()  # closing restores too
    assert model_bytes(model) == nominal


def test_with_no_section_nothing_changes(tmp_path):
    """The example task (no randomize:) in sim_node's env and with a section that varies no physics:
    the model is the compiled one to the byte after episodes, and nothing wraps a draw."""
    task = EXAMPLE / "task.yaml"
    assert read_task_file(task).randomize is None
    env = make_sim_env(SimParameters.defaults(env_id=str(task)))
    fresh = model_bytes(make_env(str(task)).unwrapped.model)
    assert randomization_of(env) is None
    episode(env, 0)
    assert model_bytes(env.unwrapped.model) == fresh and env.p == Perturbation()
    loop_only = randomized(str(task), {"action_delay": [0.01, 0.02], "observation_noise": 0.1})
    episode(loop_only, 0)
    assert model_bytes(loop_only.unwrapped.model) == fresh
    assert parse_randomize({}) is None and parse_randomize(None) is None


# A floor, a body without mass (a site holder), a ball joint (3 dofs) and three kinds of actuator.
PARTS_XML = """<mujoco>
  <worldbody>
    <geom name="floor" type="plane" size="5 5 0.1"/>
    <body name="base" pos="0 0 1">
      <joint name="slide" type="slide" axis="1 0 0" damping="0.5"/>
      <geom name="base_geom" type="box" size="0.1 0.1 0.1" mass="2"/>
      <body name="marker" pos="0 0 0.2"><site name="tip"/></body>
      <body name="arm" pos="0 0 -0.2">
        <joint name="swivel" type="ball" damping="0.2"/>
        <geom name="arm_geom" type="capsule" fromto="0 0 0 0 0 -0.3" size="0.02" mass="0.3"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="push" joint="slide" gear="3" ctrlrange="-1 1"/>
    <position name="hold" joint="slide" kp="20" kv="2" ctrlrange="-1 1"/>
    <general name="custom" joint="slide" gaintype="user" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
"""


def parts_model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(PARTS_XML)


def test_what_each_key_writes():
    """mass: `all` skips the world and the massless marker, inertia scales with the mass;
    damping: every dof of the ball joint; actuator_gain: the force at any control and state is
    the factor times the nominal, a position servo's included."""
    model = parts_model()
    section = parse_randomize({"mass": SECTION["mass"], "damping": SECTION["damping"],
                               "actuator_gain": {"actuators": ["push", "hold"], "scale": [0.5, 2]}})
    randomizer = ModelRandomizer(model, section)
    assert randomizer.targets.bodies.tolist() == [1, 3]  # base, arm: not world (0) nor marker (2)
    nominal_force = actuator_force(model)
    mass, inertia, damping = model.body_mass.copy(), model.body_inertia.copy(), model.dof_damping.copy()
    randomizer.apply(Draw(mass=np.array([1.25, 0.5]), friction=np.ones(0), damping=np.array([2.0, 3.0]),
                          actuator_gain=np.array([0.5, 1.5])))
    np.testing.assert_allclose(model.body_mass, mass * [1, 1.25, 1, 0.5])
    np.testing.assert_allclose(model.body_inertia, inertia * np.array([1, 1.25, 1, 0.5])[:, None])
    np.testing.assert_allclose(model.dof_damping, damping * [2, 3, 3, 3])
    np.testing.assert_allclose(actuator_force(model)[:2], nominal_force[:2] * [0.5, 1.5])
    assert model.body_subtreemass[1] == pytest.approx(2 * 1.25 + 0.3 * 0.5)  # mj_setConst ran
    randomizer.restore()
    assert model_bytes(model) == model_bytes(parts_model())


def actuator_force(model: mujoco.MjModel) -> np.ndarray:
    """Each actuator's force at one state and control, away from zero (a position servo off target)."""
    data = mujoco.MjData(model)
    data.qpos[0], data.qvel[0], data.ctrl[:] = 0.1, 0.5, 0.3
    mujoco.mj_forward(model, data)
    return data.actuator_force.copy()


def task_with(folder: Path, section) -> Path:
    """The example task copied into `folder`, its randomize: section `section`; the task file."""
    shutil.copytree(EXAMPLE, folder, ignore=shutil.ignore_patterns("__pycache__"))
    task = yaml.safe_load((EXAMPLE / "task.yaml").read_text())
    task["randomize"] = section
    (folder / "task.yaml").write_text(yaml.safe_dump(task, sort_keys=False))
    return folder / "task.yaml"


MASS = SECTION["mass"]
BAD_SECTIONS = {
    "not a mapping": (["mass"], "randomize: must be a mapping of mass, friction"),
    "unknown key": ({"masses": MASS}, "randomize: unknown key(s) masses (the keys are mass, friction"),
    "unknown key in an entry": ({"mass": {"body": "all", "scale": [0.7, 1.3]}},
                                "randomize.mass: unknown key(s) body (the keys are bodies, scale)"),
    "no scale": ({"mass": {"bodies": "all"}}, "randomize.mass: missing key(s) scale"),
    "body not in the model": ({"mass": {"bodies": ["cart", "wheel"], "scale": [0.7, 1.3]}},
                              "randomize.mass.bodies: the model has no body 'wheel' (its bodies: world, cart, pole)"),
    "the world body": ({"mass": {"bodies": ["world"], "scale": [0.7, 1.3]}},
                       "randomize.mass.bodies: body 'world' has no mass to scale (it is the world body)"),
    "geom not in the model": ({"friction": {"geoms": ["wheel"], "scale": [0.5, 1.5]}},
                              "randomize.friction.geoms: the model has no geom 'wheel' (its geoms: rail, cart_box"),
    "joint not in the model": ({"damping": {"joints": ["elbow"], "scale": [0.8, 1.2]}},
                               "randomize.damping.joints: the model has no joint 'elbow' (its joints: slider, hinge)"),
    "actuator not in the model": ({"actuator_gain": {"actuators": ["motor"], "scale": [0.8, 1.2]}},
                                  "randomize.actuator_gain.actuators: the model has no actuator 'motor' (its "
                                  "actuators: push)"),
    "names not a list": ({"mass": {"bodies": "cart", "scale": [0.7, 1.3]}},
                         "randomize.mass.bodies: must be all or a non-empty list of names, not 'cart'"),
    "a name twice": ({"mass": {"bodies": ["cart", "cart"], "scale": [0.7, 1.3]}},
                     "randomize.mass.bodies: names one twice"),
    "scale zero": ({"mass": {"bodies": "all", "scale": [0, 1.3]}}, "randomize.mass.scale: low 0 must be > 0"),
    "scale negative": ({"friction": {"geoms": "all", "scale": [-0.5, 1.5]}},
                       "randomize.friction.scale: low -0.5 must be > 0"),
    "scale low above high": ({"damping": {"joints": "all", "scale": [1.2, 0.8]}},
                             "randomize.damping.scale: low 1.2 is above high 0.8"),
    "scale not a pair": ({"actuator_gain": {"actuators": "all", "scale": 1.2}},
                         "randomize.actuator_gain.scale: must be [low, high], not 1.2"),
    "scale not finite": ({"mass": {"bodies": "all", "scale": [0.7, float("inf")]}},
                         "randomize.mass.scale: must be a finite number, not inf"),
    "scale too large": ({"mass": {"bodies": "all", "scale": [0.7, 1000]}},
                        "randomize.mass.scale: high 1000 is above the largest allowed, 100"),
    "delay low above high": ({"action_delay": [0.02, 0.01]}, "randomize.action_delay: low 0.02 is above high 0.01"),
    "delay negative": ({"action_delay": [-0.01, 0.01]}, "randomize.action_delay: low -0.01 must be >= 0 s"),
    "noise negative": ({"observation_noise": -0.1}, "randomize.observation_noise: must be >= 0, not -0.1"),
    "noise not a number": ({"observation_noise": "low"}, "randomize.observation_noise: must be a finite number, not "
                                                          "'low'"),
}


@pytest.mark.parametrize("case", list(BAD_SECTIONS))
def test_check_task_refuses_a_bad_section_in_one_line(tmp_path, capsys, case):
    section, says = BAD_SECTIONS[case]
    task = task_with(tmp_path / "task", section)
    with pytest.raises(SystemExit) as exit_:
        trainer_main(["check-task", str(task)])
    out, err = capsys.readouterr()
    assert exit_.value.code == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith(f"trainer: error: task {task}: {says}"), err


def test_check_task_prints_the_section(tmp_path, capsys):
    task = task_with(tmp_path / "task", {**SECTION, "friction": {"geoms": ["cart_box"], "scale": [0.5, 1.5]}})
    assert trainer_main(["check-task", str(task)]) == 0
    lines = capsys.readouterr().out.splitlines()
    start = lines.index("randomize: drawn at each reset from the episode's seed (trainer gym's exploring env; "
                        "sim_node with randomize naming this file)")
    assert lines[start + 1:start + 7] == [
        "  mass: bodies all (cart, pole): mass and inertia x uniform [0.7, 1.3], one factor each",
        "  friction: geoms cart_box: sliding friction x uniform [0.5, 1.5], one factor each",
        "  damping: joints all (slider, hinge): dof damping x uniform [0.8, 1.2], one factor each",
        "  actuator_gain: actuators all (push): force (motor strength) x uniform [0.8, 1.2], one factor each",
        "  action_delay: uniform [0, 0.02] s per episode",
        "  observation_noise: Gaussian std 0.01 in the observation's units"]
    assert trainer_main(["check-task", str(EXAMPLE / "task.yaml")]) == 0
    assert "randomize: none (the nominal model in every episode)" in capsys.readouterr().out.splitlines()


def write_section(path: Path, section) -> Path:
    path.write_text(yaml.safe_dump({"randomize": section}))
    return path


GYM_RUN = ("--steps", "300", "--learning-starts", "100", "--eval-every", "300", "--eval-episodes", "1",
           "--hidden", "32", "32", "--batch-size", "32", "--no-progress", "--threads", "1")


def test_trainer_gym_randomize_records_the_section(tmp_path, trainer):
    """HalfCheetah-v5 with --randomize FILE: summary.json, the actor, the best actor and the
    training checkpoint say what it drew from; --resume without it is refused."""
    section = write_section(tmp_path / "randomize.yaml", SECTION)
    out = tmp_path / "run"
    result = trainer("gym", "--env", "HalfCheetah-v5", "--randomize", str(section), "--out", str(out), *GYM_RUN)
    assert result.returncode == 0, result.stderr
    expected = parse_randomize(SECTION)
    assert json.loads((out / "summary.json").read_text())["randomize"] == expected.to_dict() == SECTION
    for name in ("actor.safetensors", "best_actor.safetensors"):
        assert load_policy(out / name)[1].randomize == expected
    assert load_training(out / "checkpoint.safetensors")[1].randomize == expected
    resumed = trainer("gym", "--env", "HalfCheetah-v5", "--resume", str(out / "checkpoint.safetensors"),
                      "--out", str(out), *GYM_RUN[:1], "600", *GYM_RUN[2:])
    assert resumed.returncode == 2 and "trained on randomize {'mass'" in resumed.stderr, resumed.stderr
    assert resumed.stderr.count("\n") == 1


def test_trainer_gym_takes_a_task_files_own_section(tmp_path, trainer):
    task = task_with(tmp_path / "task", {"mass": MASS, "action_delay": [0.0, 0.02]})
    out = tmp_path / "run"
    result = trainer("gym", "--env", str(task), "--out", str(out), *GYM_RUN)
    assert result.returncode == 0, result.stderr
    expected = read_task_file(task).randomize
    assert json.loads((out / "summary.json").read_text())["randomize"] == expected.to_dict()
    assert load_policy(out / "actor.safetensors")[1].randomize == expected
    plain = trainer("gym", "--env", str(EXAMPLE / "task.yaml"), "--out", str(tmp_path / "plain"), *GYM_RUN)
    assert plain.returncode == 0, plain.stderr
    assert json.loads((tmp_path / "plain" / "summary.json").read_text())["randomize"] is None
    assert load_policy(tmp_path / "plain" / "actor.safetensors")[1].randomize is None


@pytest.mark.parametrize("env_id, section, says", [
    ("HalfCheetah-v5", {"mass": {"bodies": ["thigh"], "scale": [0.7, 1.3]}},
     "randomize.mass.bodies: the model has no body 'thigh' (its bodies: world, torso, bthigh"),
    ("Pendulum-v1", {"mass": MASS}, "randomize.mass: Pendulum-v1 is not a MuJoCo env: it has no model to randomise"),
    ("HalfCheetah-v5", {"action_delay": [0.03, 0.01]}, "randomize.action_delay: low 0.03 is above high 0.01"),
])
def test_trainer_gym_refuses_a_bad_randomize_file_in_one_line(tmp_path, trainer, env_id, section, says):
    path = write_section(tmp_path / "randomize.yaml", section)
    result = trainer("gym", "--env", env_id, "--randomize", str(path), "--out", str(tmp_path / "run"), *GYM_RUN)
    assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
    assert says in result.stderr and "Traceback" not in result.stderr
    assert not (tmp_path / "run").exists()


def test_a_randomize_file_is_the_section_alone_or_a_task_file(tmp_path):
    task = task_with(tmp_path / "task", {"mass": MASS})
    assert read_randomize_file(task) == read_task_file(task).randomize == parse_randomize({"mass": MASS})
    (tmp_path / "typo.yaml").write_text(yaml.safe_dump({"randomise": {"mass": MASS}}))
    (tmp_path / "extra.yaml").write_text(yaml.safe_dump({"randomize": {"mass": MASS}, "seed": 3}))
    with pytest.raises(Exception, match="must be a mapping with the key randomize"):
        read_randomize_file(tmp_path / "typo.yaml")
    with pytest.raises(Exception, match="unknown key"):
        read_randomize_file(tmp_path / "extra.yaml")


def test_a_checkpoints_randomize_is_checked_as_a_task_files():
    """Metadata from anyone: a malformed section is one CheckpointError line, a good one comes back equal."""
    from ddpg_ros.ddpg.checkpoint import CheckpointError, PolicyMeta
    from ddpg_ros.ddpg.config import DDPGConfig

    meta = PolicyMeta("HalfCheetah-v5", 17, 6, [-1.0] * 6, [1.0] * 6, DDPGConfig(), randomize=parse_randomize(SECTION))
    assert PolicyMeta.from_dict(json.loads(json.dumps(meta.to_dict()))) == meta
    for bad, says in ((["mass"], "randomize: must be a mapping"), ({"mass": {"bodies": "all", "scale": [0, 2]}},
                                                                   "randomize.mass.scale: low 0 must be > 0")):
        with pytest.raises(CheckpointError, match=f"checkpoint metadata is malformed: {says}"):
            PolicyMeta.from_dict({**meta.to_dict(), "randomize": bad})


def test_resolve_refuses_muscle_and_user_actuators():
    section = parse_randomize({"actuator_gain": {"actuators": ["custom"], "scale": [0.8, 1.2]}})
    with pytest.raises(Exception, match="'custom' has a muscle or user gain or bias"):
        resolve(parts_model(), section)
    assert isinstance(parse_randomize(SECTION), Randomization)


def replay(published: list, answers: dict, params: SimParameters) -> tuple[np.ndarray, list[dict]]:
    """What sim_node's env made from `params` (sim_env.make_sim_env) gives for the published
    episodes: reset(seed) first, later resets unseeded as sim_node does, each step the answer
    to the observation before it; and each episode's draw as sim_node's stats file says it."""
    env, seen, draws = make_sim_env(params), [], []
    randomized = randomized_env_of(env)
    for m in published:
        if m.step == 0:
            seen.append(env.reset(seed=params.seed if m.episode == 0 else None)[0])
            if randomized.randomization is not None:
                draws.append({"episode": m.episode, **randomized.current.to_dict(randomized.randomization)})
        else:
            seen.append(env.step(np.asarray(answers[m.episode, m.step - 1], dtype=np.float64))[0])
    env.close()
    return np.array(seen), draws


def test_sim_node_publishes_randomised_episodes(tmp_path, ros):
    """sim_node with `randomize` naming the task file itself: what it published is the randomised
    env's replay to float32 precision, episode after episode, and in every episode the nominal
    model's replay of the same actions parts from it. Its stats file says each episode's draw
    (the replay's), and /diagnostics the section and the last episode's draw."""
    from ddpg_ros_msgs.msg import Action, Observation
    from diagnostic_msgs.msg import DiagnosticArray

    task = task_with(tmp_path / "task", SECTION)
    params = {"env_id": str(task), "randomize": str(task), "mode": "lockstep", "action_timeout": 2.0, "seed": 3,
              "max_steps": 90, "max_episode_steps": 30, "stats_file": str(tmp_path / "sim.json")}
    probe = ros.probe()
    diagnostics = probe.record(DiagnosticArray, "/diagnostics")
    pub, published, answers = probe.publisher(Action, "action"), [], {}

    def answer(o) -> None:
        published.append(o)
        if not (o.terminated or o.truncated):
            answers[o.episode, o.step] = [0.8 * np.sin(0.3 * o.step)]
            pub.publish(Action(header=o.header, episode=o.episode, step=o.step, action=answers[o.episode, o.step]))

    probe.subscribe(Observation, "observation", answer)
    sim = ros.node("sim_node", params)
    probe.spin_until(lambda: sim.proc.poll() is not None, 120, "sim_node to finish its 90 steps")
    assert sim.stop() == 0, sim.log()
    stats = json.loads((tmp_path / "sim.json").read_text())
    probe.spin_until(lambda: len(published) >= stats["steps"] + stats["episodes"], 10, "the last observations")
    assert stats["deadline_misses"] == 0 and not any(m.fallback_action for m in published), stats
    sent = np.array([m.observation for m in published], dtype=np.float64)
    ros_params = {k: v for k, v in params.items() if k in ("env_id", "randomize", "seed", "max_episode_steps")}
    randomised, draws = replay(published, answers, SimParameters.defaults(**ros_params))
    nominal, no_draws = replay(published, answers, SimParameters.defaults(**{**ros_params, "randomize": ""}))
    said = stats["randomize"]
    assert said["section"] == SECTION and said["elements"]["mass"] == ["cart", "pole"] and no_draws == []
    assert said["episodes"] == draws and len(draws) == stats["episodes"], (said["episodes"], draws)
    assert stats["model_scale"] == {"mass_scale": 1.0, "friction_scale": 1.0, "gain_scale": 1.0}
    probe.spin_until(lambda: diagnostics, 10, "sim_node's last /diagnostics")
    (loop,) = [s for s in diagnostics[-1][1].status if s.name.endswith("sim_node: loop")]
    values = {v.key: v.value for v in loop.values}
    assert json.loads(values["randomize"]) == SECTION and json.loads(values["randomize_draw"]) == draws[-1]
    np.testing.assert_allclose(sent, randomised, atol=1e-4)
    episodes = sorted({m.episode for m in published})
    assert len(episodes) >= 3, episodes
    for e in episodes:
        rows = [i for i, m in enumerate(published) if m.episode == e and m.step > 0]
        assert np.abs(sent[rows] - nominal[rows]).max() > 1e-2, e


@pytest.mark.parametrize("section, says", [
    ({"mass": {"bodies": ["torso"], "scale": [0.7, 1.3]}}, "randomize.mass.bodies: the model has no body 'torso'"),
    ({"damping": {"joints": "all", "scale": [1.2, 0.8]}}, "randomize.damping.scale: low 1.2 is above high 0.8"),
])
def test_sim_node_refuses_a_bad_randomize_file_in_one_fatal_line(tmp_path, ros, section, says):
    path = write_section(tmp_path / "randomize.yaml", section)
    sim = ros.node("sim_node", {"env_id": str(EXAMPLE / "task.yaml"), "randomize": str(path)})
    assert sim.wait(60) == 2, sim.log()
    lines = sim.log().strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("[FATAL]") and says in lines[0], lines


BAGS_RUN = ("--updates", "400", "--log-every", "100", "--eval-every", "400", "--eval-episodes", "1",
            "--hidden", "32", "32", "--batch-size", "32", "--threads", "1", "--no-progress")


def test_trainer_bags_learns_from_the_randomised_episodes_sim_node_recorded(tmp_path, ros, trainer):
    """sim_node with `randomize` records its episodes (a recorder's bag; its stats file says
    each one's draw), and a trainer bags run ingests every step of them and trains on them."""
    from helpers.recording_support import record_loop

    task = task_with(tmp_path / "task", SECTION)
    (tmp_path / "rec").mkdir()
    loop = record_loop(ros, tmp_path / "rec", env_id=str(task), steps=600, max_episode_steps=100,
                       exploration="gaussian", sigma=0.5, sim_params={"randomize": str(task)})
    assert loop.recorder_exit == 0 and loop.sim["deadline_misses"] == 0, loop.sim
    drawn = loop.sim["randomize"]
    assert drawn["section"] == SECTION and len(drawn["episodes"]) == loop.sim["episodes"] >= 5, drawn
    assert len({tuple(e["mass"]) for e in drawn["episodes"]}) == len(drawn["episodes"])  # a model each
    out = tmp_path / "run"
    result = trainer("bags", str(loop.bag), "--out", str(out), *BAGS_RUN)
    assert result.returncode == 0, result.stdout + result.stderr
    assert re.search(r"stopped \(updates\) after 400 updates on 600 transitions", result.stdout), result.stdout
    with (out / "train_stats.csv").open() as f:
        rows = [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]
    assert [int(r["update"]) for r in rows] == [100, 200, 300, 400]
    # Every reward is positive (up to 1 a step), so Q of the data's states climbs from ~0 towards
    # their discounted returns as the critic learns them (measured: 0.57, 1.11, 1.45, 1.87, its
    # loss 0.36 to 0.12-0.17).
    assert rows[-1]["q_mean"] > rows[0]["q_mean"] > 0 and min(r["critic_loss"] for r in rows[1:]) < rows[0][
        "critic_loss"], rows
    _, meta = load_policy(out / "actor.safetensors")
    assert meta.env_id == str(task) and meta.step == 400
