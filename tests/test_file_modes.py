"""The files the project writes get the mode open() gives a new file: 0666 less the umask
(ddpg_ros.atomic for the atomic ones, the bag's .mcap streamed), not 0600 whatever it is."""

from __future__ import annotations

import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from helpers.ros_testing import BIN, ROOT

pytestmark = pytest.mark.timeout(300)

# A bag written by the recorder's writer: one short recorded episode.
WRITE_BAG = textwrap.dedent("""
    import sys
    sys.path.insert(0, sys.argv[2])
    from helpers.bags_support import Episode, make_loop, write_loop
    from ddpg_ros.bags import BagWriter
    with BagWriter(sys.argv[1]) as writer:
        write_loop(writer, make_loop([Episode(5, "truncated")]))
""")


def run_under_umask(umask: int, tmp_path: Path) -> None:
    """The trainer (a short `trainer gym` run and `trainer interface`) and a bag writer, side by side."""
    runs = [
        [str(BIN / "trainer"), "gym", "--env", "Pendulum-v1", "--steps", "40", "--eval-every", "40",
         "--eval-episodes", "1", "--learning-starts", "20", "--batch-size", "8", "--hidden", "8", "8",
         "--out", str(tmp_path / "run"), "--no-progress"],
        [str(BIN / "trainer"), "interface", "--env", "HalfCheetah-v5", "--out", str(tmp_path / "interface.yaml")],
        [sys.executable, "-c", WRITE_BAG, str(tmp_path / "bag"), str(ROOT / "tests")],
    ]
    procs = [subprocess.Popen(cmd, umask=umask, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              text=True) for cmd in runs]
    for cmd, proc in zip(runs, procs):
        out, _ = proc.communicate(timeout=240)
        assert proc.returncode == 0, f"{cmd}: exit {proc.returncode}\n{out}"


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o027, 0o640), (0o002, 0o664)], ids=["022", "027", "002"])
def test_written_files_honour_the_umask(tmp_path, umask, mode):
    run_under_umask(umask, tmp_path)
    written = [tmp_path / "run" / name for name in
               ("actor.safetensors", "best_actor.safetensors", "checkpoint.safetensors", "summary.json")]
    written += [tmp_path / "interface.yaml", tmp_path / "bag" / "metadata.yaml", *(tmp_path / "bag").glob("*.mcap")]
    assert len(written) == 7, written  # one .mcap
    modes = {path.relative_to(tmp_path).as_posix(): oct(stat.S_IMODE(path.stat().st_mode)) for path in written}
    assert modes == dict.fromkeys(modes, oct(mode))
    assert not list(tmp_path.rglob(".*.tmp"))  # no temporary file left beside them
