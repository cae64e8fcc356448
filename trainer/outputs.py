"""One training run's outputs in its folder, for `trainer gym` and `trainer bags` alike: the
exported actor (actor.safetensors for policy_node, with --publish-actor also on its topic) and
the training checkpoint behind it, the learning curve, the RunRecord (best actor, TensorBoard
scalars, summary.json) and, with --video, a clip of each new best (videos/, trainer.video);
`trainer bags`' learning statistics (train_stats.csv) beside them."""

from __future__ import annotations

import csv
import time
from pathlib import Path
from typing import TYPE_CHECKING, Callable

from ddpg_ros.ddpg.checkpoint import PolicyMeta, save_policy, save_training
from ddpg_ros.ddpg.config import DDPGConfig
from ddpg_ros.envs import env_identity
from ddpg_ros.randomization import randomization_of
from ddpg_ros.run_files import CURVE_CSV, CURVE_PNG, POLICY_FILE, TRAINING_FILE, VIDEOS_DIR, eval_clip
from trainer.curve import LearningCurve
from trainer.run_record import RunRecord
from trainer.video import Clip, ClipRecorder, gif_bytes

if TYPE_CHECKING:  # rclpy: imported only with --publish-actor
    from trainer.actor_publisher import ActorPublisher

STATS_FIELDS = ("update", "transitions", "critic_loss", "actor_loss", "q_mean", "updates_per_s", "wall_s")


def policy_meta(env, env_id: str, config: DDPGConfig, step: int, version: int) -> PolicyMeta:
    """The policy file's description of an actor for `env` (its own observation: the base
    env's, whatever the wrappers the training saw it through) and the randomize section it drew from."""
    env_id, task_digest = env_identity(env, env_id)
    return PolicyMeta(
        env_id=env_id, obs_dim=env.unwrapped.observation_space.shape[0], act_dim=env.action_space.shape[0],
        action_low=env.action_space.low.tolist(), action_high=env.action_space.high.tolist(),
        config=config, step=step, policy_version=version, task_digest=task_digest, randomize=randomization_of(env),
    )


class RunOutputs:
    """The files of one run in `out`, made once per run; `publisher` (--publish-actor's, opened
    and closed by the command) is held here only."""

    def __init__(self, out: Path, record: RunRecord, curve_title: str | None, resume: bool,
                 publisher: ActorPublisher | None = None, video: bool = False, log: Callable[[str], None] = print):
        """`curve_title`: the learning curve's plot title, None for a run without evaluations
        (no curve); `resume`: the curve already in `out` goes on; `video`: --video's clips; `log`:
        where their lines go."""
        self.out, self.record, self.curve_title, self.publisher = Path(out), record, curve_title, publisher
        self.out.mkdir(parents=True, exist_ok=True)
        self.curve = LearningCurve(self.out / CURVE_CSV, resume=resume) if curve_title is not None else None
        self.video, self.log = video, log
        self.clips: ClipRecorder | None = None

    def export(self, agent, meta: PolicyMeta, progress: dict) -> None:
        """The training checkpoint for --resume (with `progress`), then the actor for policy_node
        (each atomic) and, with --publish-actor, the same bytes on its topic. In this order a kill
        between the two leaves the checkpoint ahead of the actor, never behind: a resumed run then
        exports nothing older than the actor policy_node runs. A signed actor's version is the
        publisher's (above its key's earlier runs), in the files too."""
        if self.publisher is not None:
            meta = self.publisher.numbered(meta)
        save_training(self.out / TRAINING_FILE, agent, meta, progress)
        save_policy(self.out / POLICY_FILE, agent.actor, meta)
        if self.publisher is not None:
            self.publisher.publish_file(self.out / POLICY_FILE, meta)

    def keep_if_best(self, step: int, return_mean: float, return_std: float, actor, meta: PolicyMeta) -> bool:
        """An evaluation told to the record: True when it is the best so far (best_actor.safetensors)."""
        return self.record.evaluated(step, return_mean, return_std, actor, meta)

    def clip_of_best(self, at: int, env, act, seed: int) -> Clip | None:
        """With --video, the clip of the evaluation at `at` (env step or update) that set a new
        best: its first episode (`seed`, `act`) on the evaluation `env` again, rendered into
        videos/eval-<at>.mp4 and, with --tensorboard, as eval/video; None without a clip."""
        if not self.video:
            return None
        if self.clips is None:
            self.clips = ClipRecorder(env, keep_small=self.record.scalars.enabled)
        clip = self.clips.record(self.out / VIDEOS_DIR / eval_clip(at), act, seed)
        if clip is not None:
            if clip.small:
                height, width = clip.small[0].shape[:2]
                self.record.scalars.add_clip("eval/video", gif_bytes(clip.small, clip.fps), width, height, at)
            self.log(f"new best at {at}: {clip.describe()}")
        return clip

    def add_curve_row(self, **row) -> dict:
        """A learning-curve row (with the best so far), appended to the CSV and plotted; the row."""
        row = dict(row, best_return_mean=self.record.best.return_mean, best_step=self.record.best.step)
        self.curve.append(**row)
        self.curve.plot(self.out / CURVE_PNG, self.curve_title)
        return row

    def close(self) -> None:
        if self.clips is not None:
            self.clips.close()
        self.record.close()


class TrainStats:
    """train_stats.csv: losses and mean Q every --log-every updates, with the update rate since the last row."""

    def __init__(self, path: Path, append: bool, start: float):
        """`start`: the run's start (monotonic), from which wall_s counts."""
        new = not (append and path.exists())
        self.file = path.open("w" if new else "a", newline="")
        self.writer = csv.DictWriter(self.file, STATS_FIELDS)
        if new:
            self.writer.writeheader()
        self.start = start
        self.begin(0)

    def begin(self, update: int) -> None:
        """Updates start now, at `update`: the first row's rate counts from here."""
        self.window_start, self.window_update = time.monotonic(), update

    def write(self, update: int, transitions: int, critic_loss: float, actor_loss: float, q_mean: float) -> dict:
        now = time.monotonic()
        since = update - self.window_update
        row = dict(update=update, transitions=transitions, critic_loss=round(critic_loss, 5),
                   actor_loss=round(actor_loss, 5), q_mean=round(q_mean, 4),
                   updates_per_s=round(since / max(now - self.window_start, 1e-9), 1),
                   wall_s=round(now - self.start, 2))
        self.begin(update)
        self.writer.writerow(row)
        self.file.flush()
        return row

    def __enter__(self) -> "TrainStats":
        return self

    def __exit__(self, *exc) -> None:
        self.file.close()
