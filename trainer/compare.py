"""`trainer compare RUN...`: several run folders side by side, from what each one wrote
(summary.json, learning_curve.csv and --video's clips): a table, and their learning curves in one PNG."""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

from ddpg_ros.errors import OptionError
from ddpg_ros.run_files import CURVE_CSV, SUMMARY_JSON, VIDEOS_DIR


@dataclass
class Run:
    path: Path
    summary: dict
    curve: list[dict]  # {'step', 'return'}: the learning curve's evaluations
    clip: Path | None = None  # the newest clip in its videos/ (--video, the demo's final actor)

    @property
    def label(self) -> str:
        return str(self.path)


def load_runs(paths: list[Path]) -> list[Run]:
    """Each folder's summary and curve; OptionError naming the first folder that is not a run."""
    runs = []
    for path in paths:
        try:
            summary = json.loads((path / SUMMARY_JSON).read_text())
        except FileNotFoundError:
            raise OptionError(f"{path} holds no {SUMMARY_JSON}: not a run folder of trainer gym / bags") from None
        except (OSError, ValueError) as exc:
            raise OptionError(f"{path / SUMMARY_JSON} is unreadable: {exc}") from None
        curve = []
        if (path / CURVE_CSV).exists():
            with (path / CURVE_CSV).open(newline="") as f:
                curve = [{"step": float(r["step"]), "return": float(r["eval_return_mean"])} for r in csv.DictReader(f)]
        runs.append(Run(path, summary, curve, last_clip(path)))
    return runs


def last_clip(run: Path) -> Path | None:
    """The run's newest clip: the last new best's videos/eval-N.mp4, or the demo's final.mp4 after it."""
    clips = sorted((run / VIDEOS_DIR).glob("*.mp4"), key=lambda p: (p.stat().st_mtime_ns, p.name))
    return clips[-1] if clips else None


def _evaluation(entry: dict | None) -> str:
    """A summary's final or best evaluation as 'return @ step'."""
    return "-" if not entry else f"{entry['return_mean']:.1f} @ {entry['step']}"


def table(runs: list[Run]) -> str:
    header = ("run", "command", "env", "algo", "preset", "seed", "progress", "final return", "best return",
              "speed", "last clip")
    lines = [header]
    for run in runs:
        s = run.summary
        progress = f"{s['steps']} steps" if "steps" in s else f"{s.get('updates', '?')} updates"
        speed = f"{s['steps_per_s']:.0f} steps/s" if "steps_per_s" in s else (
            f"{s['updates_per_s']:.0f} upd/s" if "updates_per_s" in s else "-")
        lines.append((run.label, s.get("command", "?"), s.get("env", "?"), s.get("algo", "?"), s.get("preset", "?"),
                      str(s.get("seed", "?")), progress, _evaluation(s.get("final")), _evaluation(s.get("best")),
                      speed, str(run.clip) if run.clip else "-"))
    widths = [max(len(row[i]) for row in lines) for i in range(len(header))]
    return "\n".join("  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip() for row in lines)


def plot_curves(runs: list[Run], png: Path) -> None:
    import matplotlib  # lazy: only --plot draws, and `trainer --help` imports this module

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=110)
    for run in runs:
        if run.curve:
            ax.plot([r["step"] for r in run.curve], [r["return"] for r in run.curve], marker="o", label=run.label)
    ax.set_xlabel("environment steps (trainer bags: transitions)")
    ax.set_ylabel("noise-free evaluation return")
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png)
    plt.close(fig)
