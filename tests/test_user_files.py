"""ddpg_ros.user_files: what a path someone else set may name, refused before anything is read."""

from __future__ import annotations

import os
import threading

import pytest

from ddpg_ros.user_files import UserFileError, read_regular_file, user_path


def test_a_regular_file_is_read_up_to_its_limit(tmp_path):
    path = tmp_path / "f"
    path.write_bytes(b"x" * 100)
    assert read_regular_file(path, "file", 100) == b"x" * 100
    with pytest.raises(UserFileError, match="100 bytes, more than the 99 allowed"):
        read_regular_file(path, "file", 99)


def test_devices_folders_fifos_and_unknown_homes_are_refused_at_once(tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    cases = {"/dev/zero": "a character device", str(tmp_path): "a directory", str(fifo): "a FIFO",
             str(tmp_path / "missing"): "no such file", "~nosuchuser_ddpg/x": "no such user's home folder"}
    for path, reason in cases.items():
        done = []
        reader = threading.Thread(target=lambda: done.append(_refusal(path)), daemon=True)
        reader.start()
        reader.join(5)  # a FIFO with no writer would block a plain open() forever
        assert done and reason in done[0], (path, done)


def _refusal(path: str) -> str:
    with pytest.raises(UserFileError) as caught:
        read_regular_file(path, "checkpoint", 1 << 20)
    return str(caught.value)


def test_user_path_expands_the_home_folder():
    assert user_path("~/x", "file") == user_path(os.path.expanduser("~/x"), "file")


def test_task_and_interface_files_that_are_fifos_are_refused_without_blocking(tmp_path):
    """A path an actor's metadata names (its env id) reaches read_task_file on a node that takes
    actors from anyone: a FIFO there must be an error, not a read that never returns."""
    from ddpg_ros.interface.file import InterfaceError, load_interface
    from ddpg_ros.task.task_file import TaskError, read_task_file

    fifo = tmp_path / "task.yaml"
    os.mkfifo(fifo)
    for read, error in ((read_task_file, TaskError), (load_interface, InterfaceError)):
        done = []

        def refuse(read=read, error=error):
            with pytest.raises(error, match="a FIFO"):
                read(fifo)
            done.append(True)

        reader = threading.Thread(target=refuse, daemon=True)
        reader.start()
        reader.join(5)
        assert done, f"{read.__name__} blocked on a FIFO"
