"""What a --video clip costs (trainer.video): one episode recorded as trainer gym|bags --video and
trainer eval --video record it, against the same episode unrendered, per env.

    .venv/bin/python benchmarks/clip_cost.py [--envs HalfCheetah-v5 examples/cart_pole/task.yaml]
        [--frames 500] [--out docs/images/clip-frame.png]

Uniform random actions (seeded): the physics and the picture move as an actor's would. Episodes
that end early (the cart-pole's pole falls) are recorded again from the next seed until --frames
frames are made; the cost of a whole episode is then its frames times the cost of one. --out
saves the middle frame of the first env's first clip as a PNG (the docs' picture).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from trainer.video import ClipRecorder, prepare_gl


def measure(env_id: str, frames: int, png: Path | None) -> dict:
    """Seconds per frame recorded and per frame unrendered, and the episode's full length in frames."""
    from ddpg_ros.envs import make_env
    from trainer.evaluation import run_episode

    env = make_env(env_id)
    env.action_space.seed(0)
    recorder, made, recorded_s, plain_s, seed = ClipRecorder(env), 0, 0.0, 0.0, 0
    with tempfile.TemporaryDirectory() as folder:
        while made < frames:
            clip = recorder.record(Path(folder) / f"{seed}.mp4", lambda _: env.action_space.sample(), seed)
            if clip is None:
                raise SystemExit("no GL backend: see the line above")
            if png is not None and seed == 0:
                _save_middle_frame(clip.path, png)
            env.action_space.seed(seed)
            started = time.perf_counter()
            run_episode(env, lambda _: env.action_space.sample(), seed)
            plain_s += time.perf_counter() - started
            made, recorded_s, seed = made + clip.frames, recorded_s + clip.render_s, seed + 1
            env.action_space.seed(seed)
    recorder.close()
    episode = env.spec.max_episode_steps + 1
    env.close()
    return {"env": env_id, "frames": made, "episodes": seed, "recorded_ms": 1000 * recorded_s / made,
            "plain_ms": 1000 * plain_s / made, "episode_frames": episode}


def _save_middle_frame(clip: Path, png: Path) -> None:
    import imageio

    with imageio.get_reader(clip) as reader:
        frames = [np.asarray(f) for f in reader]
    png.parent.mkdir(parents=True, exist_ok=True)
    imageio.v3.imwrite(png, frames[len(frames) // 2])
    print(f"wrote {png} (frame {len(frames) // 2} of {len(frames)}, {clip.name})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", nargs="+", default=["HalfCheetah-v5", "examples/cart_pole/task.yaml"])
    parser.add_argument("--frames", type=int, default=500)
    parser.add_argument("--out", type=Path, help="the first env's middle frame as a PNG")
    args = parser.parse_args()
    prepare_gl()
    print("| env | frames | ms per frame, recorded | ms per frame, unrendered | s per whole episode (frames) |")
    print("| --- | --- | --- | --- | --- |")
    for i, env_id in enumerate(args.envs):
        m = measure(env_id, args.frames, args.out if i == 0 else None)
        whole = m["episode_frames"] * m["recorded_ms"] / 1000
        print(f"| {m['env']} | {m['frames']} in {m['episodes']} episodes | {m['recorded_ms']:.1f} | "
              f"{m['plain_ms']:.2f} | {whole:.1f} ({m['episode_frames']}) |", flush=True)


if __name__ == "__main__":
    main()
