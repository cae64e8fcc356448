"""Clips of what an actor does: one noise-free episode rendered offscreen by MuJoCo
(`mujoco.Renderer`) and written as an H.264 mp4 by imageio with imageio-ffmpeg (its wheel brings
ffmpeg), for `trainer gym|bags --video` (videos/eval-<step or update>.mp4 at each new best),
`trainer eval --video FILE.mp4` and the demo's final clip; with --tensorboard a smaller GIF of the
same episode too, as torch's `add_video` writes one.

Only the recorded episode is rendered: evaluation and training never touch a GL context. The
GL backend is MuJoCo's MUJOCO_GL, read once as mujoco is imported: a user's own value is kept,
else `prepare_gl` picks egl (osmesa where only libOSMesa is installed) before the import. Where
no backend can start, one line says what to install and the run goes on without clips.
"""

from __future__ import annotations

import ctypes.util
import io
import math
import os
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
from tqdm import tqdm

from ddpg_ros.envs import env_dt, task_env_of
from ddpg_ros.errors import OptionError

# 480x360, 4:3: HalfCheetah renders a frame in 22 ms here with Mesa's llvmpipe (AMD EPYC, 2 shared
# cores, shadows off), 1000 frames in 20-25 s; twice the pixels would double that.
WIDTH, HEIGHT = 480, 360
# MuJoCo's shadow maps cost llvmpipe 3.5x a frame: 77 against 22 ms (HalfCheetah), 52 against 13
# (the cart-pole). A GPU would draw them for free, but one look everywhere keeps clips comparable.
SHADOWS = False
# ffmpeg's veryfast preset: 1.2 s per 200 HalfCheetah frames against medium's 2.35 s, 9 % larger.
ENCODER_OPTIONS = ["-preset", "veryfast"]
TENSORBOARD_FPS = 10  # the GIF's rate, and half the size: a GIF takes 8-10 kB a frame at 240x180
GL_INSTALL = ("install EGL (Debian: apt-get install libegl1 libegl-mesa0) and leave MUJOCO_GL unset or egl, "
              "or OSMesa (libosmesa6) with MUJOCO_GL=osmesa")


def prepare_gl(environ=os.environ) -> None:
    """MUJOCO_GL for offscreen rendering, chosen before mujoco is imported (it reads the variable
    once, then): a user's own is kept; else egl, which Mesa gives any machine with libEGL, or
    osmesa where only libOSMesa is found. Once mujoco is imported, its backend stays."""
    if "mujoco" in sys.modules or environ.get("MUJOCO_GL"):
        return
    only_osmesa = ctypes.util.find_library("EGL") is None and ctypes.util.find_library("OSMesa") is not None
    environ["MUJOCO_GL"] = "osmesa" if only_osmesa else "egl"


def check_renderable(env, env_id: str, option: str = "--video") -> None:
    """OptionError unless `env` is a MuJoCo env (gymnasium's MuJoCo ids, task files): the frames
    are MuJoCo's."""
    import mujoco  # lazy: see prepare_gl

    if not isinstance(getattr(env.unwrapped, "model", None), mujoco.MjModel):
        raise OptionError(f"{option} renders a MuJoCo model, and {env_id} has none (gymnasium's MuJoCo ids such "
                          "as HalfCheetah-v5 and task files have one)")


def clip_fps(env) -> float:
    """Frames per second of a clip: one frame per env step, so the clip plays in the episode's own time."""
    dt = env_dt(env)
    return 1.0 / dt if dt else float(env.metadata.get("render_fps") or 30)


@dataclass
class Clip:
    """One recorded episode: its file, return and length, and (with TensorBoard) its small frames."""

    path: Path
    frames: int
    episode_return: float
    fps: float
    render_s: float
    small: list[np.ndarray] = field(default_factory=list)

    def describe(self) -> str:
        return (f"clip {self.path}: {self.frames} frames ({self.frames - 1} steps, {(self.frames - 1) / self.fps:.1f} s "
                f"of episode at {self.fps:g} fps), return {self.episode_return:.2f}, made in {self.render_s:.1f} s")


class ClipRecorder:
    """Renders episodes of one env (the evaluation env) into clips. Its GL context is made at
    the first clip; where that fails, the reason is said once and every later clip is skipped."""

    def __init__(self, env, keep_small: bool = False):
        """`keep_small`: keep TensorBoard's frames."""
        self.env, self.keep_small = env, keep_small
        self.renderer = None
        self.camera = None
        self.failed = False

    def record(self, path: Path, act: Callable[[np.ndarray], np.ndarray], seed: int) -> Clip | None:
        """The episode from `seed` with `act` (observation -> env action), a frame after the reset
        and after each step, written to `path` (atomically); None when no GL backend can start."""
        from trainer.evaluation import run_episode  # lazy: evaluation imports envs that import mujoco

        if not self._ready():
            return None
        started, fps = time.perf_counter(), clip_fps(self.env)
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_name(f".{path.stem}.partial{path.suffix}")
        every = _tensorboard_every(fps)
        clip = Clip(path, 0, 0.0, fps, 0.0)
        writer = _mp4_writer(partial, fps)

        def frame(env) -> None:
            pixels = self._render()
            writer.append_data(pixels)
            if self.keep_small and clip.frames % every == 0:
                clip.small.append(pixels[::2, ::2].copy())
            clip.frames += 1

        try:
            clip.episode_return = run_episode(self.env, act, seed, after=frame)[0]
        except BaseException:  # a Ctrl-C (trainer eval) or a failure: no half clip is left behind
            writer.close()
            partial.unlink(missing_ok=True)
            raise
        writer.close()
        os.replace(partial, path)
        clip.render_s = time.perf_counter() - started
        return clip

    def _ready(self) -> bool:
        """The renderer, made once; False (said once) where no GL backend can start."""
        if self.renderer is not None or self.failed:
            return not self.failed
        import mujoco  # lazy: see prepare_gl

        model = self.env.unwrapped.model
        width = min(WIDTH, model.vis.global_.offwidth) // 2 * 2  # H.264's 4:2:0 needs even sizes
        height = min(HEIGHT, model.vis.global_.offheight) // 2 * 2
        with warnings.catch_warnings(record=True) as said:  # glfw warns before it fails: said in our line
            warnings.simplefilter("always")
            try:
                self.renderer = mujoco.Renderer(model, height, width)
            # Each backend fails its own way: ImportError (EGL or OSMesa libraries missing),
            # OpenGL's NullFunctionError (MUJOCO_GL=osmesa without libOSMesa), mujoco.FatalError
            # (glfw or glx without a display), RuntimeError (EGL without a device).
            except Exception as exc:  # noqa: BLE001 - any of them means: no clips, the run goes on
                self.failed = True
                _no_gl(exc, [str(w.message) for w in said])
                return False
        self.camera = camera_of(self.env)
        return True

    def _render(self) -> np.ndarray:
        import mujoco

        base = self.env.unwrapped
        if self.camera is None:  # the default view is framed on the robot as the episode starts
            self.camera = default_camera(base.model, base.data)
        self.renderer.update_scene(base.data, self.camera)
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = SHADOWS
        return self.renderer.render()

    def close(self) -> None:
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None


def _no_gl(exc: Exception, warned: list[str]) -> None:
    """The one line where no GL backend starts: which one, why, what to install."""
    reason = " ".join(str(exc).split()).split(". ")[0][:160]
    also = f"; {' '.join(warned[0].split())[:100]}" if warned else ""
    tqdm.write(f"trainer: warning: no video: MuJoCo cannot start its GL backend MUJOCO_GL="
               f"{os.environ.get('MUJOCO_GL', '(unset: glfw)')} ({type(exc).__name__}: {reason}{also}); "
               f"{GL_INSTALL}; going on without clips", file=sys.stderr)


def camera_of(env) -> int | None:
    """A task file's `camera:` (its id in the model, checked as the task was made), else None:
    the default view (default_camera), made at the first frame."""
    task_env = task_env_of(env)
    return task_env.layout.camera if task_env is not None else None


def default_camera(model, data):
    """A tracking view of the root body (body 1, the world's first child), from the side and a
    little above, at three times the radius of the robot's geoms: it follows a running robot, where
    gymnasium's own default for HalfCheetah is a fixed free camera it runs out of in seconds."""
    import mujoco

    camera = mujoco.MjvCamera()
    if model.nbody < 2:  # only the world: the model's own free camera
        mujoco.mjv_defaultFreeCamera(model, camera)
        return camera
    camera.type, camera.trackbodyid = mujoco.mjtCamera.mjCAMERA_TRACKING, 1
    geoms = np.flatnonzero(model.body_rootid[model.geom_bodyid] == 1)
    if len(geoms):
        reach = np.linalg.norm(data.geom_xpos[geoms] - data.subtree_com[1], axis=1) + model.geom_rbound[geoms]
        radius = float(reach.max())
    else:
        radius = float(model.stat.extent) / 2
    camera.distance = 3.0 * max(radius, 0.05)
    camera.azimuth, camera.elevation = 90.0, -15.0
    return camera


def _mp4_writer(path: Path, fps: float):
    import imageio  # lazy: only --video writes clips

    return imageio.get_writer(path, format="FFMPEG", mode="I", fps=fps, codec="libx264", macro_block_size=1,
                              ffmpeg_log_level="error", output_params=ENCODER_OPTIONS)


def gif_bytes(frames: list[np.ndarray], fps: float) -> bytes:
    """The frames as an animated GIF, each shown for its share of the episode (TensorBoard's clip)."""
    import imageio  # lazy: see _mp4_writer

    buffer = io.BytesIO()
    duration_ms = math.ceil(1000 * _tensorboard_every(fps) / fps)
    imageio.v3.imwrite(buffer, np.stack(frames), extension=".gif", duration=duration_ms, loop=0)
    return buffer.getvalue()


def _tensorboard_every(fps: float) -> int:
    """TensorBoard's GIF keeps every n-th frame: about TENSORBOARD_FPS of them a second."""
    return max(1, round(fps / TENSORBOARD_FPS))
