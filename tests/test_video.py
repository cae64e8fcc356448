"""--video's clips (trainer.video): `trainer gym|bags --video` writes videos/eval-<step or update>.mp4
of the first evaluation episode at each new best (and TensorBoard a GIF of it), `trainer eval
--video FILE.mp4` one of its first episode, `trainer compare` names each run's last clip; each
decodes with imageio to one frame per env step plus the first, and its frames change. Without a
GL backend the run goes on, saying so in one line. The training commands run as subprocesses: the
GL backend (MUJOCO_GL) is chosen before mujoco is imported, which this process has done already."""

from __future__ import annotations

import csv
import ctypes.util
import io
import os
import shutil
import subprocess
import sys
from pathlib import Path

import imageio
import numpy as np
import pytest
import yaml

from conftest import run_trainer_process
from helpers.bags_support import reacher_bag
from helpers.clips import assert_clip_of, first_episode_steps, frames_of
from helpers.tools import tool_missing
from trainer.evaluation import EVAL_SEED_OFFSET

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "cart_pole"
TASK = EXAMPLE / "task.yaml"
SMALL = ["--hidden", "32", "32", "--batch-size", "32", "--threads", "1", "--no-progress"]
PROBE = ("import mujoco; m = mujoco.MjModel.from_xml_string('<mujoco/>'); "
         "r = mujoco.Renderer(m, 8, 8); r.update_scene(mujoco.MjData(m)); r.render(); r.close()")


def _environ(**changes: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    return {**env, "PYTHONPATH": str(ROOT), **changes}


def trainer_with(environ: dict[str, str], *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "trainer.cli", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=600, env=environ)


@pytest.fixture(scope="module")
def gl():
    """MuJoCo renders offscreen here (EGL, as trainer picks by default), else the clip tests cannot run."""
    probe = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=120,
                           env=_environ(MUJOCO_GL="egl"))
    if probe.returncode != 0:
        tool_missing(f"MuJoCo cannot render with MUJOCO_GL=egl here (libegl1, libegl-mesa0): {probe.stderr[-300:]}")


@pytest.fixture(scope="module")
def cart_pole_run(gl, tmp_path_factory):
    """600 steps on the cart-pole task, evaluated at 300 and 600, with --video and --tensorboard."""
    folder = tmp_path_factory.mktemp("video")
    result = run_trainer_process(
        "gym", "--env", str(TASK), "--steps", "600", "--eval-every", "300", "--eval-episodes", "2",
        "--learning-starts", "100", "--video", "--tensorboard", str(folder / "tb"), "--out", str(folder / "run"),
        *SMALL)
    assert result.returncode == 0, result.stdout + result.stderr
    return folder, result


def best_steps(run: Path) -> list[int]:
    """The evaluations that set a new best, from the learning curve."""
    with (run / "learning_curve.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    return sorted({int(float(r["best_step"])) for r in rows})


def test_gym_writes_a_clip_of_the_first_evaluation_episode_at_each_new_best(cart_pole_run):
    folder, result = cart_pole_run
    run = folder / "run"
    steps = best_steps(run)
    assert sorted(p.name for p in (run / "videos").iterdir()) == sorted(f"eval-{s}.mp4" for s in steps)
    last = run / "videos" / f"eval-{steps[-1]}.mp4"
    assert_clip_of(last, first_episode_steps(run / "best_actor.safetensors", EVAL_SEED_OFFSET))  # --seed 0
    for step in steps:
        assert f"new best at {step}: clip {run / 'videos' / f'eval-{step}.mp4'}: " in result.stdout


def test_tensorboard_gets_the_same_clip_as_a_gif(cart_pole_run):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    folder, _ = cart_pole_run
    (log,) = (folder / "tb").iterdir()
    events = EventAccumulator(str(log), size_guidance={"images": 0})
    events.Reload()
    clips = events.Images("eval/video")
    assert [c.step for c in clips] == best_steps(folder / "run")
    last = clips[-1]
    gif = imageio.v3.imread(io.BytesIO(last.encoded_image_string), index=None, extension=".gif")
    mp4 = frames_of(folder / "run" / "videos" / f"eval-{last.step}.mp4")
    # 240x180 at 10 fps: every 5th frame of the 50 fps clip
    assert (last.width, last.height) == (240, 180) and gif.shape[1:3] == (180, 240)
    assert len(gif) == (len(mp4) + 4) // 5


def test_compare_names_each_runs_last_clip(cart_pole_run, trainer):
    folder, _ = cart_pole_run
    result = trainer("compare", str(folder / "run"))
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines()[0].endswith("last clip")
    last = folder / "run" / "videos" / f"eval-{best_steps(folder / 'run')[-1]}.mp4"
    assert result.stdout.splitlines()[1].endswith(str(last))


def test_eval_records_its_first_episode(cart_pole_run, tmp_path):
    folder, _ = cart_pole_run
    actor, clip = folder / "run" / "best_actor.safetensors", tmp_path / "clips" / "first.mp4"
    result = run_trainer_process("eval", str(actor), "--episodes", "2", "--seed", "3", "--video", str(clip))
    assert result.returncode == 0, result.stdout + result.stderr
    steps = first_episode_steps(actor, 3)
    assert f"clip {clip}: {steps + 1} frames ({steps} steps, " in result.stdout
    assert "return" in result.stdout.splitlines()[-1] and result.stderr == ""
    assert_clip_of(clip, steps)


def test_a_gymnasium_mujoco_id_is_recorded_too(gl, tmp_path):
    run = tmp_path / "run"
    result = run_trainer_process("gym", "--env", "InvertedPendulum-v5", "--steps", "300", "--eval-every", "300",
                                 "--eval-episodes", "1", "--video", "--out", str(run), *SMALL)
    assert result.returncode == 0, result.stdout + result.stderr
    assert [p.name for p in (run / "videos").iterdir()] == ["eval-300.mp4"]
    assert_clip_of(run / "videos" / "eval-300.mp4", first_episode_steps(run / "best_actor.safetensors", EVAL_SEED_OFFSET))


def test_bags_records_each_new_best_by_its_update(gl, tmp_path):
    bag, run = reacher_bag(tmp_path / "bag", episodes=2, length=100), tmp_path / "run"
    result = run_trainer_process("bags", str(bag), "--env", "Reacher-v5", "--updates", "100", "--eval-every", "50",
                                 "--eval-episodes", "1", "--video", "--out", str(run), *SMALL)
    assert result.returncode == 0, result.stdout + result.stderr
    names = sorted(p.name for p in (run / "videos").iterdir())
    assert "eval-0.mp4" in names and set(names) <= {"eval-0.mp4", "eval-50.mp4", "eval-100.mp4"}
    last = max(int(n[5:-4]) for n in names)
    # The best actor is the last best's: its first evaluation episode (seed 1000000) is the clip.
    assert_clip_of(run / "videos" / f"eval-{last}.mp4",
                   first_episode_steps(run / "best_actor.safetensors", EVAL_SEED_OFFSET, "Reacher-v5"))


def test_a_task_files_camera_is_what_the_clip_shows(cart_pole_run, tmp_path, trainer):
    folder, _ = cart_pole_run
    shutil.copytree(EXAMPLE, tmp_path / "task")
    xml = (tmp_path / "task" / "cart_pole.xml").read_text()
    camera = '<camera name="above" pos="0 -0.5 3" xyaxes="1 0 0 0 1 0.2"/>\n    <light'
    (tmp_path / "task" / "cart_pole.xml").write_text(xml.replace("<light", camera, 1))
    task = yaml.safe_load(TASK.read_text()) | {"camera": "above"}
    (tmp_path / "task" / "task.yaml").write_text(yaml.safe_dump(task, sort_keys=False))
    checked = trainer("check-task", str(tmp_path / "task" / "task.yaml"))
    assert "camera: above (camera #0 of the model): --video records through it" in checked.stdout.splitlines()
    clips = []
    for env_id, name in ((tmp_path / "task" / "task.yaml", "above.mp4"), (TASK, "tracking.mp4")):
        result = run_trainer_process("eval", str(folder / "run" / "best_actor.safetensors"), "--episodes", "1",
                                     "--env", str(env_id), "--video", str(tmp_path / name))
        assert result.returncode == 0, result.stdout + result.stderr
        clips.append(frames_of(tmp_path / name))
    assert len(clips[0]) == len(clips[1])  # the same episode through two cameras
    assert np.abs(clips[0][0].astype(int) - clips[1][0]).mean() > 5


def _failing_gl() -> str:
    """A MUJOCO_GL that cannot start here: OSMesa without its library, else GLX without a display."""
    return "osmesa" if ctypes.util.find_library("OSMesa") is None else "glx"


def test_without_a_gl_backend_one_line_says_what_to_install_and_the_run_goes_on(tmp_path):
    environ = {k: v for k, v in _environ(MUJOCO_GL=_failing_gl()).items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    run = tmp_path / "run"
    result = trainer_with(environ, "gym", "--env", str(TASK), "--steps", "300", "--eval-every", "150",
                          "--eval-episodes", "1", "--learning-starts", "50", "--video", "--out", str(run), *SMALL)
    assert result.returncode == 0, result.stdout + result.stderr
    said = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(said) == 1 and said[0].startswith("trainer: warning: no video: MuJoCo cannot start its GL backend "
                                                 f"MUJOCO_GL={_failing_gl()} ("), result.stderr
    assert "apt-get install libegl1 libegl-mesa0" in said[0] and "going on without clips" in said[0]
    assert (run / "actor.safetensors").exists() and "final noise-free return" in result.stdout
    assert not list(run.rglob("*.mp4"))
    evaluated = trainer_with(environ, "eval", str(run / "actor.safetensors"), "--episodes", "2",
                             "--video", str(tmp_path / "clip.mp4"))
    assert evaluated.returncode == 0 and "return" in evaluated.stdout, evaluated.stdout + evaluated.stderr
    assert evaluated.stderr.count("\n") == 1 and "no video" in evaluated.stderr
    assert not list(tmp_path.glob("*.mp4")) and not list(tmp_path.glob(".*"))


@pytest.mark.parametrize("args, message", [
    (["gym", "--env", "Pendulum-v1", "--steps", "10", "--video"],
     "--video renders a MuJoCo model, and Pendulum-v1 has none"),
    (["bags", str(EXAMPLE), "--video"], "--video records the evaluations that set a new best: give --eval-every N"),
    (["eval", "ACTOR", "--video", "clip.gif"], "--video clip.gif: give a file name ending in .mp4"),
])
def test_video_options_that_cannot_be_used_are_one_line(tmp_path, trainer, args, message):
    args = [str(tmp_path / "actor.safetensors") if a == "ACTOR" else a for a in args]
    result = trainer(*args, "--out", str(tmp_path / "run")) if args[0] != "eval" else trainer(*args)
    assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
    assert result.stderr.startswith("trainer: error: ") and message in result.stderr
    assert not (tmp_path / "run").exists()


def test_pendulums_eval_refuses_video(tmp_path, trainer):
    run = tmp_path / "run"
    assert trainer("gym", "--env", "Pendulum-v1", "--steps", "200", "--eval-every", "200", "--eval-episodes", "1",
                   "--out", str(run), *SMALL).returncode == 0
    result = trainer("eval", str(run / "actor.safetensors"), "--video", str(tmp_path / "clip.mp4"))
    assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
    assert "--video renders a MuJoCo model, and Pendulum-v1 has none" in result.stderr
