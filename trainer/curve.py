"""The learning curve: one CSV row per evaluation, and its plot as PNG."""

from __future__ import annotations

import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # no display on servers and in CI
import matplotlib.pyplot as plt  # noqa: E402

# best_*: the best evaluation so far (its actor is best_actor.safetensors), at env step
# (trainer gym) or update (trainer bags) best_step.
CURVE_FIELDS = ("step", "episodes", "eval_return_mean", "eval_return_std",
                "train_return_recent", "wall_s", "steps_per_s", "best_return_mean", "best_step")


class LearningCurve:
    def __init__(self, csv_path: Path, resume: bool = False):
        """A new curve, or with `resume` the rows already in `csv_path` continued."""
        self.csv_path = Path(csv_path)
        self.rows: list[dict] = []
        if resume and self.csv_path.exists():
            with self.csv_path.open(newline="") as f:
                reader = csv.DictReader(f)
                self.rows = [{k: float(v) for k, v in row.items() if v not in (None, "")} for row in reader]
            if tuple(reader.fieldnames or ()) == CURVE_FIELDS:
                return
        # New, or written by a version with other columns: (re)written with these.
        with self.csv_path.open("w", newline="") as f:
            writer = csv.DictWriter(f, CURVE_FIELDS)
            writer.writeheader()
            writer.writerows(self.rows)

    def append(self, **row) -> None:
        self.rows.append(row)
        # Append and flush each row: a run stopped midway keeps its curve so far.
        with self.csv_path.open("a", newline="") as f:
            csv.DictWriter(f, CURVE_FIELDS).writerow(row)

    def plot(self, png_path: Path, title: str) -> None:
        steps = [r["step"] for r in self.rows]
        mean = [r["eval_return_mean"] for r in self.rows]
        std = [r["eval_return_std"] for r in self.rows]
        fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
        ax.plot(steps, mean, marker="o", label="noise-free evaluation (mean)")
        ax.fill_between(steps, [m - s for m, s in zip(mean, std)], [m + s for m, s in zip(mean, std)],
                        alpha=0.25, label="+-1 std")
        ax.set_xlabel("environment steps")
        ax.set_ylabel("return")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right")
        fig.tight_layout()
        fig.savefig(png_path)
        plt.close(fig)
