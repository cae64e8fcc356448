"""`trainer gym` and `trainer eval` as a user runs them: real processes, real gymnasium."""

import csv
import pickle

import pytest
import torch

from ddpg_ros.ddpg.checkpoint import load_policy

# A run short enough for every test: 300 random steps, then 300 steps with updates.
SHORT = ["--env", "Pendulum-v1", "--steps", "600", "--eval-every", "300", "--eval-episodes", "2",
         "--learning-starts", "300", "--hidden", "32", "32", "--batch-size", "32", "--no-progress"]


def _curve(out):
    with (out / "learning_curve.csv").open() as f:
        return list(csv.DictReader(f))


def test_gym_run_writes_curve_plot_and_loadable_checkpoints(tmp_path, trainer):
    out = tmp_path / "run"
    result = trainer("gym", *SHORT, "--out", str(out))
    assert result.returncode == 0, result.stderr
    rows = _curve(out)
    assert [int(r["step"]) for r in rows] == [300, 600]
    assert {"step", "eval_return_mean", "eval_return_std"} <= set(rows[0])
    assert (out / "learning_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    actor, meta = load_policy(out / "actor.safetensors")
    assert meta.env_id == "Pendulum-v1" and meta.step == 600 and meta.action_high == [2.0]
    assert "final noise-free return" in result.stdout
    evaluated = trainer("eval", str(out / "actor.safetensors"), "--episodes", "2")
    assert evaluated.returncode == 0 and "Pendulum-v1: return" in evaluated.stdout


def test_same_seed_same_curve_other_seed_other_curve(tmp_path, trainer):
    runs = {}
    for name, seed in (("a", "3"), ("b", "3"), ("c", "4")):
        result = trainer("gym", *SHORT, "--seed", seed, "--out", str(tmp_path / name))
        assert result.returncode == 0, result.stderr
        runs[name] = [(r["eval_return_mean"], r["eval_return_std"]) for r in _curve(tmp_path / name)]
    assert runs["a"] == runs["b"]
    assert runs["a"] != runs["c"]


def test_resume_continues_the_curve(tmp_path, trainer):
    out = tmp_path / "run"
    assert trainer("gym", *SHORT, "--out", str(out)).returncode == 0
    more = [a if a != "600" else "900" for a in SHORT]
    result = trainer("gym", *more, "--out", str(out), "--resume", str(out / "checkpoint.safetensors"))
    assert result.returncode == 0, result.stderr
    assert [int(r["step"]) for r in _curve(out)] == [300, 600, 900]


def test_output_that_is_not_a_terminal_gets_the_evaluation_lines_and_no_progress_bar(tmp_path, trainer):
    # No --no-progress: the output goes into strings, not a terminal, as into a log file.
    result = trainer("gym", *[a for a in SHORT if a != "--no-progress"], "--out", str(tmp_path / "run"))
    assert result.returncode == 0, result.stderr
    assert "\r" not in result.stdout + result.stderr
    evaluated = [line.split()[1] for line in result.stdout.splitlines() if "eval return" in line]
    assert evaluated == ["300", "600"], result.stdout


@pytest.mark.parametrize("env_id, message", [
    ("NoSuchEnv-v0", "cannot make gymnasium env 'NoSuchEnv-v0'"),
    ("CartPole-v1", "Discrete action space; DDPG needs a continuous Box"),
])
def test_bad_env_fails_clearly_and_writes_nothing(tmp_path, trainer, env_id, message):
    out = tmp_path / "run"
    result = trainer("gym", "--env", env_id, "--steps", "10", "--out", str(out))
    assert result.returncode == 2
    assert message in result.stderr and "Traceback" not in result.stderr
    assert not out.exists()


def test_existing_run_is_not_overwritten_unasked(tmp_path, trainer):
    out = tmp_path / "run"
    out.mkdir()
    (out / "learning_curve.csv").write_text("precious\n")
    result = trainer("gym", *SHORT, "--out", str(out))
    assert result.returncode == 2 and "already holds a run" in result.stderr
    assert (out / "learning_curve.csv").read_text() == "precious\n"


def _bad_checkpoints(tmp_path, good_file):
    """Damaged copies of `good_file` (a training checkpoint for --resume, an actor for eval: each
    command checks its header names the kind it reads) and two pickles, by what refuses them."""
    good = good_file.read_bytes()
    tmp_path.mkdir(exist_ok=True)
    truncated = tmp_path / "truncated.safetensors"
    truncated.write_bytes(good[: len(good) // 3])
    pickled = tmp_path / "pickled.pt"
    torch.save({"actor": torch.zeros(3)}, pickled)
    raw_pickle = tmp_path / "raw.pkl"
    raw_pickle.write_bytes(pickle.dumps({"actor": [1, 2, 3]}))
    return {"truncated or corrupt": truncated, "refuses to unpickle": pickled, "refuses to unpickle ": raw_pickle}


def test_bad_checkpoints_fail_clearly_and_leave_the_run_untouched(tmp_path, trainer):
    good_dir = tmp_path / "good"
    assert trainer("gym", *SHORT, "--out", str(good_dir)).returncode == 0
    before = {p.name: p.read_bytes() for p in good_dir.iterdir()}
    for message, path in _bad_checkpoints(tmp_path / "training", good_dir / "checkpoint.safetensors").items():
        resumed = trainer("gym", *SHORT, "--out", str(good_dir), "--resume", str(path))
        assert resumed.returncode == 2 and message.strip() in resumed.stderr, resumed.stderr
    for message, path in _bad_checkpoints(tmp_path / "policy", good_dir / "actor.safetensors").items():
        evaluated = trainer("eval", str(path))
        assert evaluated.returncode == 2 and message.strip() in evaluated.stderr, evaluated.stderr
    assert {p.name: p.read_bytes() for p in good_dir.iterdir()} == before


def test_checkpoint_with_wrong_shapes_fails_clearly(tmp_path, trainer):
    good_dir = tmp_path / "good"
    assert trainer("gym", *SHORT, "--out", str(good_dir)).returncode == 0
    # A Pendulum actor (3 inputs) evaluated on MountainCar (2 inputs).
    result = trainer("eval", str(good_dir / "actor.safetensors"), "--env", "MountainCarContinuous-v0")
    assert result.returncode == 2 and "is for obs 3 / act 1" in result.stderr
    # ... and resumed there: refused before anything is written.
    out = tmp_path / "mountaincar"
    resumed = trainer("gym", *SHORT, "--env", "MountainCarContinuous-v0", "--out", str(out),
                      "--resume", str(good_dir / "checkpoint.safetensors"))
    assert resumed.returncode == 2 and "was trained on Pendulum-v1, not --env MountainCarContinuous-v0" in resumed.stderr
    assert not out.exists()


def test_pendulum_is_learned_in_6k_steps(tmp_path, trainer):
    """The best of its evaluations, as best_actor.safetensors keeps it: a run's curve is not monotone
    (seed 0: -1437, -188, -149 at 2k, 4k, 6k steps, then -534 at 8k and -149 at 10k, AMD EPYC). The
    20k-step run this was (235 s of a 12-minute suite) is a benchmark: benchmarks/seeds.py."""
    out = tmp_path / "pendulum"
    result = trainer("gym", "--env", "Pendulum-v1", "--steps", "6000", "--eval-every", "2000",
                     "--eval-episodes", "10", "--seed", "0", "--no-progress", "--out", str(out), timeout=1200)
    assert result.returncode == 0, result.stderr
    # Learned, against what random actions get (about -1225 over 10 episodes; this run's best
    # evaluation is far above), as trainer bags' learning test measures it, not a fixed return.
    from trainer.evaluation import random_policy_return

    best = max(float(row["eval_return_mean"]) for row in _curve(out))
    random_return = random_policy_return("Pendulum-v1")
    assert best >= random_return + 900, (_curve(out), random_return)


def test_ctrl_c_saves_where_the_run_stopped_and_a_resume_goes_on_from_there(tmp_path, trainer):
    """SIGINT mid-run: the run evaluates and saves at the step it reached (curve, actor and
    checkpoint), says so, exits 130 (a Ctrl-C), and --resume continues from that step. The SIGINT
    comes twice, 10 ms apart, as `ros2 launch` forwards a terminal's Ctrl-C to a process that
    got it already: the second is ignored (before, it could cut the save short)."""
    import signal
    import subprocess
    import sys
    import time

    from ddpg_ros.ddpg.checkpoint import load_training

    out = tmp_path / "run"
    args = [a for a in SHORT if a not in ("--steps", "600")]
    proc = subprocess.Popen([sys.executable, "-m", "trainer", "gym", *args, "--steps", "100000", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    end = time.monotonic() + 120
    while not ((out / "learning_curve.csv").exists() and len(_curve(out)) >= 2):  # at 300, 600: it is learning
        assert proc.poll() is None and time.monotonic() < end, proc.communicate()[0]
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    time.sleep(0.01)
    proc.send_signal(signal.SIGINT)
    output = proc.communicate(timeout=60)[0]
    assert proc.returncode == 130 and "Traceback" not in output, output
    rows = _curve(out)
    stopped_at = int(rows[-1]["step"])
    assert f"interrupted after step {stopped_at}: evaluating and saving" in output and "stopped (interrupted)" in output
    _, meta, progress = load_training(out / "checkpoint.safetensors")
    assert progress["step"] == stopped_at and meta.step == stopped_at >= 600
    assert load_policy(out / "actor.safetensors")[1].step == stopped_at
    resumed = trainer("gym", *args, "--steps", str(stopped_at + 100), "--out", str(out),
                      "--resume", str(out / "checkpoint.safetensors"))
    assert resumed.returncode == 0, resumed.stderr
    assert int(_curve(out)[-1]["step"]) == stopped_at + 100
