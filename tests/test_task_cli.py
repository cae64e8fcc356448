"""`trainer check-task` and `trainer interface --env task.yaml` on the cart-pole example, and
every bad task input the issue names, refused by `trainer check-task` and `trainer gym` alike:
exit status 2, one line on stderr naming the key, no traceback, nothing written."""

from __future__ import annotations

import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import pytest
import yaml

from ddpg_ros.interface.file import FLOAT64_ARRAY, JOINT_STATE, load_interface
from trainer.cli import main as trainer_main

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "cart_pole"
TASK = EXAMPLE / "task.yaml"


def test_check_task_prints_the_layouts_and_the_reward_range(trainer):
    result = trainer("check-task", str(TASK))
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert f"model {EXAMPLE / 'cart_pole.xml'}" in lines
    assert "  timestep 0.005 s x frame skip 4 = control period 0.02 s (50 Hz)" in lines
    assert "observation: 7 values, in this order" in lines  # 2 + 2 + 3
    assert re.search(r"^  \[0:2\]  size 2  joints position  slider, hinge$", result.stdout, re.M)
    assert re.search(r"^  \[2:4\]  size 2  joints velocity  slider, hinge$", result.stdout, re.M)
    assert re.search(r"^  \[4:7\]  size 3  sensors +pole_gyro$", result.stdout, re.M)
    assert "  [0]  push  drives slider  in [-1, 1]" in lines
    assert "episode: 500 steps (10 s)" in result.stdout and "hinge position uniform in [-0.2, 0.2]" in result.stdout
    assert "camera: none named; --video tracks the root body cart from the side" in lines
    reward = re.search(r"^reward .*reward\.py:balance over 100 random actions \(seed 0\): min (\S+) mean (\S+) "
                       r"max (\S+); episodes ended: (\d+) terminated, (\d+) truncated$", result.stdout, re.M)
    assert reward, result.stdout
    low, mean, high = (float(reward[i]) for i in (1, 2, 3))
    assert -0.1 <= low <= mean <= high <= 1.0  # cos(angle) (1 - (x/2)^2) - 0.01 a^2, |angle| < 0.6, |x| < 1.9
    assert result.stderr == ""


def test_interface_print_is_check_tasks_report_and_seeded(capsys):
    reports = []
    for argv in (["check-task", str(TASK)], ["interface", "--env", str(TASK), "--print"],
                 ["check-task", str(TASK), "--seed", "1"]):
        assert trainer_main(argv) == 0
        reports.append(capsys.readouterr().out)
    assert reports[0] == reports[1]
    assert reports[0].splitlines()[:-1] == reports[2].splitlines()[:-1] and reports[0] != reports[2]


def test_interface_file_for_the_task(tmp_path, capsys):
    out = tmp_path / "interface.yaml"
    assert trainer_main(["interface", "--env", str(TASK), "--out", str(out)]) == 0
    interface = load_interface(out)
    joint_sources = interface.observation[:2]
    assert [(s.topic, s.type_name, s.joints, s.field) for s in joint_sources] == [
        ("joint_states", JOINT_STATE, ("slider", "hinge"), "position"),
        ("joint_states", JOINT_STATE, ("slider", "hinge"), "velocity")]
    gyro = interface.observation[2]
    assert (gyro.topic, gyro.type_name, gyro.indices) == ("sensors/pole_gyro", FLOAT64_ARRAY, (0, 1, 2))
    assert len(interface.observation) == 3 and interface.obs_dim == 7
    sink = interface.action
    assert (sink.topic, sink.type_name, sink.joints) == ("forward_command_controller/commands", FLOAT64_ARRAY,
                                                         ("slider",))
    assert interface.trigger == "joint_states" and interface.rate_hz == 0
    assert f"wrote {out}" in capsys.readouterr().out


def test_a_sensor_name_that_is_no_ros_topic_name_is_refused_where_topics_are_made(tmp_path, capsys):
    """trainer gym trains on it (no ROS); trainer interface, which would name sensors/pole.gyro, refuses it."""
    folder = tmp_path / "task"
    shutil.copytree(EXAMPLE, folder, ignore=shutil.ignore_patterns("__pycache__"))
    model = folder / "cart_pole.xml"
    model.write_text(model.read_text().replace('name="pole_gyro"', 'name="pole.gyro"'))
    task = folder / "task.yaml"
    task.write_text(task.read_text().replace("{sensors: [pole_gyro]}", "{sensors: [pole.gyro]}"))
    assert trainer_main(["check-task", str(task)]) == 0
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_:
        trainer_main(["interface", "--env", str(task), "--out", str(tmp_path / "i.yaml")])
    stderr = capsys.readouterr().err
    assert exit_.value.code == 2 and stderr.count("\n") == 1 and "sensor 'pole.gyro' cannot be published" in stderr
    assert not (tmp_path / "i.yaml").exists()


TWO_MOTORS = """<mujoco>
  <worldbody>
    <body name="a"><joint name="ja" type="slide" axis="1 0 0"/><geom type="sphere" size="0.1" mass="1"/></body>
    <body name="b"><joint name="jb" type="slide" axis="0 1 0"/><geom type="sphere" size="0.1" mass="1"/></body>
    <site name="origin"/>
  </worldbody>
  <actuator>
    <motor name="push_a" joint="ja" ctrlrange="-1 1"/>
    <motor name="push_b" joint="jb" ctrlrange="-2 2"/>
  </actuator>
  <sensor><jointpos name="where_b" joint="jb"/><framepos name="where_a" objtype="body" objname="a"/></sensor>
</mujoco>
"""


def test_a_sensors_only_task_acts_on_its_first_sensor_and_names_joints_in_action_order(tmp_path, capsys):
    (tmp_path / "two.xml").write_text(TWO_MOTORS)
    (tmp_path / "reward.py").write_text("def zero(obs, action, next_obs):\n    return 0.0\n")
    task = {"model": "two.xml", "control_period": 0.002, "observation": [{"sensors": ["where_a", "where_b"]}],
            "action": {"actuators": ["push_b", "push_a"]}, "reward": "reward.py:zero", "episode_steps": 10}
    (tmp_path / "task.yaml").write_text(yaml.safe_dump(task))
    out = tmp_path / "interface.yaml"
    assert trainer_main(["interface", "--env", str(tmp_path / "task.yaml"), "--out", str(out)]) == 0
    interface = load_interface(out)
    assert [(s.topic, s.indices) for s in interface.observation] == [("sensors/where_a", (0, 1, 2)),
                                                                     ("sensors/where_b", (0,))]
    assert interface.trigger == "sensors/where_a" and interface.action.joints == ("jb", "ja")
    assert trainer_main(["check-task", str(tmp_path / "task.yaml")]) == 0
    assert "  [1]  push_a  drives ja  in [-1, 1]" in capsys.readouterr().out.splitlines()


@dataclass(frozen=True)
class BadTask:
    """The example task with one thing wrong, and what the one-line error must say."""
    says: tuple[str, ...]                        # the key first, then the reason
    task: Callable[[dict], object] | None = None  # edits the task's data
    xml: tuple[str, str] | None = None           # (old, new) in cart_pole.xml
    reward: str | None = None                    # reward.py's text
    raw: str | None = None                       # the task file's text, whole


BALL_AND_FREE = ("</worldbody>",
                 '<body pos="0 1 1"><joint name="wobble" type="ball"/><geom type="sphere" size="0.05"/></body>'
                 '<body pos="0 2 1"><freejoint name="drift"/><geom type="sphere" size="0.05"/></body></worldbody>')


def _joints(names):
    return lambda task: task["observation"][0].update(joints=names)


BAD_TASKS = {
    "model does not compile": BadTask(("model", "cart_pole.xml", "line"), xml=('type="slide"', 'type="slidy"')),
    "model is not XML": BadTask(("model", "Line number="), xml=("</worldbody>", "</wordlbody>")),
    "model path does not exist": BadTask(("model", "no such file", "cart_pole2.xml"),
                                         task=lambda t: t.update(model="cart_pole2.xml")),
    "joint not in the model": BadTask(("observation[0].joints", "'pole_hinge'", "slider, hinge"),
                                      task=_joints(["slider", "pole_hinge"])),
    "sensor not in the model": BadTask(("observation[2].sensors", "'gyro'", "cart_accel, pole_gyro"),
                                       task=lambda t: t["observation"][2].update(sensors=["gyro"])),
    "actuator not in the model": BadTask(("action.actuators", "'motor'", "its actuators: push"),
                                         task=lambda t: t.update(action={"actuators": ["motor"]})),
    "ball joint": BadTask(("observation[0].joints", "wobble is a ball joint", "JointState"),
                          task=_joints(["slider", "wobble"]), xml=BALL_AND_FREE),
    "free joint": BadTask(("observation[0].joints", "drift is a free joint", "JointState"),
                          task=_joints(["slider", "drift"]), xml=BALL_AND_FREE),
    "camera not in the model": BadTask(("camera: the model has no camera 'side'", "(its cameras: none)"),
                                       task=lambda t: t.update(camera="side")),
    "control_period not whole timesteps": BadTask(("control_period", "0.013", "whole number", "try 0.015"),
                                                  task=lambda t: t.update(control_period=0.013)),
    "missing key": BadTask(("missing key(s) reward",), task=lambda t: t.pop("reward")),
    "unknown key": BadTask(("unknown key(s) episode_length", "episode_steps"),
                           task=lambda t: t.update(episode_length=t.pop("episode_steps"))),
    "unknown key in an entry": BadTask(("observation[1]", "unknown key(s) fields", "joints, field"),
                                       task=lambda t: t["observation"][1].update(fields="velocity")),
    "YAML syntax error": BadTask(("not YAML", "line 2"), raw="model: cart_pole.xml\nobservation: [{joints: [a}\n"),
    "actuator without ctrlrange": BadTask(("action.actuators", "push has no ctrlrange"),
                                          xml=(' ctrllimited="true" ctrlrange="-1 1"', "")),
    "reward fails to import": BadTask(("reward", "importing", "ModuleNotFoundError", "no_such_module"),
                                      reward="import no_such_module\n"),
    "reward function missing": BadTask(("reward", "no function 'balance'"), reward="def other(o, a, n):\n    return 0\n"),
    "reward raises": BadTask(("reward", "raised ZeroDivisionError"), reward="def balance(o, a, n):\n    return 1 / 0\n"),
    "reward returns a non-number": BadTask(("reward", "returned 'high'", "a finite number"),
                                           reward="def balance(o, a, n):\n    return 'high'\n"),
    "reward raises a message of two lines": BadTask(("reward", "raised ValueError: first second"),
                                                    reward="def balance(o, a, n):\n    raise ValueError('first\\nsecond')\n"),
    "reward returns an array": BadTask(("reward", "returned array([0.01524158, 0.01524158,", "a finite number"),
                                       reward="import numpy as np\n\ndef balance(o, a, n):\n"
                                              "    return np.square(n - 0.123456789)  # not summed\n"),
    "reward returns NaN": BadTask(("reward", "returned nan", "a finite number"),
                                  reward="def balance(o, a, n):\n    return float('nan')\n"),
    # The file's own keys and values (task_file.py), refused before the model is compiled.
    "file is not a mapping": BadTask(("must be a mapping with the keys model, control_period",),
                                     raw="- model: cart_pole.xml\n"),
    "model not a string": BadTask(("model: must be the path of an MJCF file, not 3",),
                                  task=lambda t: t.update(model=3)),
    "empty observation entry": BadTask(("observation[1]: must be {joints: [...], field: position|velocity} or",),
                                       task=lambda t: t["observation"].__setitem__(1, {})),
    "observation entry with joints and sensors": BadTask(
        ("observation[0]: must be {joints: [...], field: position|velocity} or {sensors: [...]}",),
        task=lambda t: t["observation"][0].update(sensors=["pole_gyro"])),
    "bad field": BadTask(("observation[1].field", "one of position, velocity, not 'acceleration'"),
                         task=lambda t: t["observation"][1].update(field="acceleration")),
    "joint named twice": BadTask(("observation[0].joints", "names one twice: ['hinge', 'hinge']"),
                                 task=_joints(["hinge", "hinge"])),
    "camera not a name": BadTask(("camera: must be the name of a camera of the model, not 3",),
                                 task=lambda t: t.update(camera=3)),
    "action not a mapping": BadTask(("action: must be {actuators: [...]}",), task=lambda t: t.update(action=["push"])),
    "reward without a colon": BadTask(("reward: give MODULE:FUNCTION", "not 'reward.py'"),
                                      task=lambda t: t.update(reward="reward.py")),
    "control_period zero": BadTask(("control_period: must be > 0, not 0",), task=lambda t: t.update(control_period=0)),
    "control_period negative": BadTask(("control_period: must be > 0, not -0.02",),
                                       task=lambda t: t.update(control_period=-0.02)),
    "episode_steps not whole": BadTask(("episode_steps: must be a whole number >= 1, not 10.5",),
                                       task=lambda t: t.update(episode_steps=10.5)),
    "episode_steps zero": BadTask(("episode_steps: must be a whole number >= 1, not 0",),
                                  task=lambda t: t.update(episode_steps=0)),
    # Every error of `reset` (task_file._reset and _reset_range, then layout's joint lookup).
    "reset not a mapping": BadTask(("reset: must be {noise: half-width, joints: {name: [low, high]}}",),
                                   task=lambda t: t.update(reset=0.01)),
    "reset unknown key": BadTask(("reset: unknown key(s) spread", "the keys are noise, joints"),
                                 task=lambda t: t["reset"].update(spread=0.1)),
    "reset.noise not a number": BadTask(("reset.noise: must be a finite number, not 'small'",),
                                        task=lambda t: t["reset"].update(noise="small")),
    "reset.noise negative": BadTask(("reset.noise: must be >= 0, not -0.01",),
                                    task=lambda t: t["reset"].update(noise=-0.01)),
    "reset.joints not a mapping": BadTask(("reset.joints: must map joint names to [low, high]",),
                                          task=lambda t: t["reset"].update(joints=["hinge"])),
    "reset range not a pair": BadTask(("reset.joints.hinge: must be [low, high]",),
                                      task=lambda t: t["reset"].update(joints={"hinge": [-0.2, 0, 0.2]})),
    "reset bound not a number": BadTask(("reset.joints.hinge: must be a finite number, not inf",),
                                        task=lambda t: t["reset"].update(joints={"hinge": [-0.2, float("inf")]})),
    "reset low above high": BadTask(("reset.joints.hinge: low 0.2 is above high -0.2",),
                                    task=lambda t: t["reset"].update(joints={"hinge": [0.2, -0.2]})),
    "reset joint not in the model": BadTask(("reset.joints: the model has no joint 'pole'", "slider, hinge"),
                                            task=lambda t: t["reset"].update(joints={"pole": [-0.2, 0.2]})),
    "reset ball joint": BadTask(("reset.joints: wobble is a ball joint", "only hinge and slide"),
                                task=lambda t: t["reset"].update(joints={"wobble": [-0.2, 0.2]}), xml=BALL_AND_FREE),
}


def write_bad_task(folder: Path, bad: BadTask) -> Path:
    """The example's three files in `folder`, with `bad`'s change made; the task file's path."""
    shutil.copytree(EXAMPLE, folder)
    if bad.xml:
        xml = (folder / "cart_pole.xml").read_text()
        assert bad.xml[0] in xml, "the example changed: this case no longer breaks it"
        (folder / "cart_pole.xml").write_text(xml.replace(bad.xml[0], bad.xml[1]))
    if bad.reward is not None:
        (folder / "reward.py").write_text(bad.reward)
    if bad.raw is not None:
        (folder / "task.yaml").write_text(bad.raw)
    elif bad.task:
        task = yaml.safe_load(TASK.read_text())
        bad.task(task)
        (folder / "task.yaml").write_text(yaml.safe_dump(task, sort_keys=False))
    return folder / "task.yaml"


def assert_refused(returncode: int, stderr: str, bad: BadTask, task: Path) -> None:
    assert returncode == 2, stderr
    assert stderr.endswith("\n") and stderr.count("\n") == 1, f"not one line:\n{stderr}"
    assert stderr.startswith(f"trainer: error: task {task}: ") and "Traceback" not in stderr
    for words in bad.says:
        assert words in stderr, f"{words!r} is not in {stderr!r}"


@pytest.mark.parametrize("case", list(BAD_TASKS))
def test_check_task_refuses_bad_input_in_one_line(tmp_path, trainer, case):
    """A real `trainer check-task`: whatever else (a warning, a log line) reached stderr would show."""
    task = write_bad_task(tmp_path / "task", BAD_TASKS[case])
    result = trainer("check-task", str(task))
    assert_refused(result.returncode, result.stderr, BAD_TASKS[case], task)
    assert result.stdout == ""


@pytest.mark.parametrize("case", list(BAD_TASKS))
def test_gym_refuses_bad_input_in_one_line_and_writes_nothing(tmp_path, capsys, case):
    """`trainer gym` in-process (the subprocess above shows the console script's stderr)."""
    task, out = write_bad_task(tmp_path / "task", BAD_TASKS[case]), tmp_path / "run"
    with pytest.raises(SystemExit) as exit_:
        trainer_main(["gym", "--env", str(task), "--steps", "10", "--out", str(out), "--no-progress"])
    assert_refused(exit_.value.code, capsys.readouterr().err, BAD_TASKS[case], task)
    assert not out.exists()


def test_check_task_meets_a_reward_that_fails_away_from_the_initial_state(tmp_path, capsys):
    """The probe at the initial state passes; one of the random actions' transitions does not."""
    reward = "def balance(o, a, n):\n    if abs(n[2]) > 0.05:\n        raise KeyError('far')\n    return 0.0\n"
    task = write_bad_task(tmp_path / "task", BadTask((), reward=reward))
    with pytest.raises(SystemExit) as exit_:
        trainer_main(["check-task", str(task)])
    stderr = capsys.readouterr().err
    assert exit_.value.code == 2 and stderr.count("\n") == 1
    assert re.fullmatch(r"trainer: error: task \S+task\.yaml: reward .*reward\.py:balance: raised KeyError: 'far' "
                        r"\(transition \d+\)\n", stderr), stderr
