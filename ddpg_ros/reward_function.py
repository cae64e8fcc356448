"""The user's reward function, as `trainer bags --reward` and a task file's `reward:` name it:

    mypkg.rewards:reach        (an importable module)
    path/to/file.py:reach      (a file)

It is called as f(obs, action, next_obs) (numpy arrays: the observations, the action in env
units) and returns a reward, or (reward, terminated). One loader and one check serve both, so
the function a robot's logs are trained with is the one its simulated task is trained with.
"""

from __future__ import annotations

import importlib
import importlib.util
import math
from pathlib import Path
from typing import Callable

import numpy as np

from ddpg_ros.errors import UserInputError

RewardFunction = Callable[[np.ndarray, np.ndarray, np.ndarray], "float | tuple[float, bool]"]
CheckedReward = Callable[[int | str, np.ndarray, np.ndarray, np.ndarray], "tuple[float, bool]"]


class RewardError(UserInputError):
    pass


def load_reward(spec: str, where: str = "--reward") -> RewardFunction:
    """The function named by MODULE:FUNCTION or path/file.py:FUNCTION (RewardError if it cannot be had);
    `where` is the option or key the spec came from, for the message."""
    module_name, sep, function_name = spec.rpartition(":")
    if not sep or not module_name or not function_name:
        raise RewardError(f"{where} {spec!r}: give MODULE:FUNCTION or path/file.py:FUNCTION")
    try:
        if module_name.endswith(".py"):
            path = Path(module_name).expanduser()
            if not path.is_file():
                raise RewardError(f"{where} {spec!r}: no such file {path}")
            loader_spec = importlib.util.spec_from_file_location(path.stem, path)
            module = importlib.util.module_from_spec(loader_spec)
            loader_spec.loader.exec_module(module)
        else:
            module = importlib.import_module(module_name)
    except RewardError:
        raise
    except Exception as exc:  # the user's module: whatever it raises at import is the user's to fix
        raise RewardError(f"{where} {spec!r}: importing {module_name} failed: {type(exc).__name__}: "
                          f"{_one_line(exc)}") from exc
    function = getattr(module, function_name, None)
    if not callable(function):
        raise RewardError(f"{where} {spec!r}: {module_name} has no function {function_name!r}")
    return function


def checked_reward(function: RewardFunction, label: str) -> CheckedReward:
    """`function` wrapped: (reward, terminated) always, RewardError naming the transition otherwise
    (`index`: the transition's number, or words saying where the call was made)."""
    def call(index: int | str, obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray) -> tuple[float, bool]:
        at = f"transition {index}" if isinstance(index, int) else index
        try:
            result = function(obs, action, next_obs)
        except Exception as exc:  # the user's code
            raise RewardError(f"{label}: raised {type(exc).__name__}: {_one_line(exc)} ({at})") from exc
        reward, terminated = result if isinstance(result, tuple) and len(result) == 2 else (result, False)
        value = np.asarray(reward, dtype=np.float64) if _is_number(reward) else None
        if value is None or value.shape != () or not math.isfinite(float(value)):
            raise RewardError(f"{label}: returned {_one_line(repr(result))} ({at}); "
                              "a finite number, or (number, terminated), is needed")
        return float(value), bool(terminated)
    return call


def _one_line(value) -> str:
    """`value` as text on one line: the programs print a user's error as one line, and an exception's
    message or a numpy array's repr (past 75 characters) can hold several."""
    return " ".join(str(value).split())


def _is_number(value) -> bool:
    try:
        return np.asarray(value, dtype=np.float64).shape == ()
    except (TypeError, ValueError):
        return False
