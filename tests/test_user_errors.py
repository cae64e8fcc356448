"""`trainer`: a user's mistake is one line `trainer: error: ...` and exit 2; a bug in the code
(any other exception, a ValueError included) keeps its traceback and is not passed off as one."""

import pytest

from trainer import cli
from trainer.commands import compare as compare_command


@pytest.mark.parametrize("options, message", [
    (["--actor-lr", "-1"], "--actor-lr must be >= 0, got -1"),
    (["--noise-sigma", "-0.1"], "--noise-sigma must be >= 0, got -0.1"),
    (["--batch-size", "0"], "--batch-size must be at least 1, got 0"),
    (["--preset", "paper", "--hidden", "64"],
     "--preset paper joins the action at the critic's hidden layer 2; --hidden 64 has 1"),
    (["--threads", "0"], "--threads must be at least 1, got 0"),
])
def test_a_bad_config_value_is_one_line_and_exit_2(trainer, tmp_path, options, message):
    out = tmp_path / "run"
    result = trainer("gym", "--env", "Pendulum-v1", "--steps", "50", "--out", str(out), *options)
    assert result.returncode == 2, result.stderr
    assert result.stderr == f"trainer: error: {message}\n"
    assert not out.exists()


def test_a_folder_that_is_not_a_run_is_one_line_and_exit_2(trainer, tmp_path):
    result = trainer("compare", str(tmp_path))
    assert result.returncode == 2
    assert result.stderr == (f"trainer: error: {tmp_path} holds no summary.json: "
                             f"not a run folder of trainer gym / bags\n")


def test_a_value_error_of_the_code_is_not_taken_for_the_users(tmp_path, monkeypatch):
    def broken_load_runs(paths):
        raise ValueError("a bug deep in the library")

    monkeypatch.setattr(compare_command, "load_runs", broken_load_runs)
    with pytest.raises(ValueError, match="a bug deep in the library"):
        cli.main(["compare", str(tmp_path)])
