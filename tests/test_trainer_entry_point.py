"""Every `trainer` command through the console script, in processes of their own, as a user types
it: the one place the entry point is proved. Every other test runs a command through
trainer.cli.main in-process (conftest's `trainer` fixture), which this file shows is the same
program: each command here does a small real job and exits 0."""

from __future__ import annotations

import subprocess
from pathlib import Path

from helpers.bags_support import reacher_bag
from helpers.ros_testing import BIN, ROOT, make_checkpoint

TINY_GYM = ["--env", "Pendulum-v1", "--steps", "40", "--eval-every", "40", "--eval-episodes", "1",
            "--learning-starts", "20", "--batch-size", "8", "--hidden", "8", "8", "--no-progress"]


def commands(tmp: Path) -> dict[str, list[str]]:
    """Each command's arguments, for an untrained Pendulum actor and a made bag in `tmp`."""
    actor = make_checkpoint(tmp / "actor.safetensors", "Pendulum-v1")
    bag = reacher_bag(tmp / "bag")
    return {
        "gym": ["gym", *TINY_GYM, "--out", str(tmp / "gym")],
        "bags": ["bags", str(bag), "--env", "Reacher-v5", "--updates", "20", "--batch-size", "16", "--hidden", "8",
                 "8", "--eval-every", "20", "--eval-episodes", "1", "--no-progress", "--out", str(tmp / "bags_run")],
        "eval": ["eval", str(actor), "--episodes", "1"],
        "export": ["export", str(actor), "--onnx", str(tmp / "actor.onnx")],
        "interface": ["interface", "--env", "InvertedPendulum-v5", "--out", str(tmp / "interface.yaml")],
        "check-task": ["check-task", str(ROOT / "examples" / "cart_pole" / "task.yaml")],
        "robustness": ["robustness", str(actor), "--obs-noise", "0", "0.1", "--episodes", "1", "--no-progress",
                       "--json", str(tmp / "grid.json")],
        "keys": ["keys", "--out", str(tmp / "keys")],
    }


def run_side_by_side(argvs: dict[str, list[str]], cwd: Path) -> dict[str, subprocess.CompletedProcess]:
    procs = {name: subprocess.Popen([str(BIN / "trainer"), *argv], cwd=cwd, stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True) for name, argv in argvs.items()}
    done = {}
    for name, proc in procs.items():
        out, err = proc.communicate(timeout=300)
        done[name] = subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
    return done


def test_every_command_runs_through_the_console_script(tmp_path):
    argvs = commands(tmp_path)
    from trainer.cli import COMMANDS

    assert set(argvs) | {"compare"} == set(COMMANDS)  # a new command gets its line here
    done = run_side_by_side(argvs, tmp_path)
    done |= run_side_by_side({"compare": ["compare", str(tmp_path / "gym"), str(tmp_path / "bags_run")]}, tmp_path)
    for name, result in done.items():
        assert result.returncode == 0 and "Traceback" not in result.stderr, (name, result.stdout, result.stderr)
    assert (tmp_path / "gym" / "actor.safetensors").is_file() and (tmp_path / "bags_run" / "actor.safetensors").is_file()
    assert (tmp_path / "actor.onnx").is_file() and (tmp_path / "interface.yaml").is_file()
    assert (tmp_path / "grid.json").is_file()
    assert (tmp_path / "keys" / "learner.key").is_file() and (tmp_path / "keys" / "learner.pub").is_file()
    assert "Pendulum-v1: return" in done["eval"].stdout
    assert "observation: 7 values" in done["check-task"].stdout


def test_a_bad_option_is_one_line_and_exit_2_from_the_console_script(tmp_path):
    result = subprocess.run([str(BIN / "trainer"), "gym", "--steps", "0"], cwd=tmp_path, capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 2 and result.stderr.strip().splitlines()[-1] == (
        "trainer: error: --steps must be at least 1"), result.stderr
