"""The task file: the user's MuJoCo model, which of its joints and sensors the actor sees, which
actuators it drives, and the reward, in one YAML file (docs/tasks.md has the reference).

    model: cartpole.xml              # MJCF, relative to this file
    control_period: 0.02             # s per action: a whole number of the model's timesteps
    observation:                     # concatenated in this order
      - {joints: [slider, hinge_1], field: position}
      - {joints: [slider, hinge_1], field: velocity}
      - {sensors: [cart_accel]}
    action: {actuators: [slide]}     # default: every actuator, in model order
    reward: cartpole_reward.py:balance
    episode_steps: 1000
    reset: {noise: 0.01, joints: {hinge_1: [-0.2, 0.2]}}
    seed_offset: 0
    randomize: {mass: {bodies: all, scale: [0.7, 1.3]}}   # ddpg_ros.randomization: drawn at each reset
    camera: side                     # the model's camera that --video records through

This module reads and checks the file's own keys and values (no MuJoCo); ddpg_ros.task.layout
checks the names against the compiled model. Every error is a TaskError naming the file and key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from ddpg_ros.errors import UserInputError
from ddpg_ros.randomization import Randomization, RandomizeError, parse_randomize
from ddpg_ros.user_files import UserFileError, read_yaml_file, user_path

REQUIRED_KEYS = ("model", "control_period", "observation", "reward", "episode_steps")
OPTIONAL_KEYS = ("action", "reset", "seed_offset", "randomize", "camera")
JOINT_FIELDS = ("position", "velocity")


class TaskError(UserInputError):
    """A task file, model or reward that cannot be used; the message names the file and key."""


@dataclass(frozen=True)
class ObservationEntry:
    """One entry of `observation`: joints' positions or velocities, or sensors' outputs."""
    joints: tuple[str, ...] = ()
    field: str = ""               # joints: position | velocity
    sensors: tuple[str, ...] = ()


@dataclass(frozen=True)
class TaskFile:
    path: Path                    # the task file, absolute
    model: Path                   # the MJCF, absolute
    control_period: float
    observation: tuple[ObservationEntry, ...]
    actuators: tuple[str, ...] | None   # None: every actuator, in model order
    reward: str                   # MODULE:FUNCTION, or an absolute path.py:FUNCTION
    episode_steps: int
    reset_noise: float
    reset_joints: tuple[tuple[str, float, float], ...]   # (joint, low, high) of qpos
    seed_offset: int
    randomize: Randomization | None = None   # None: the nominal model every episode
    camera: str | None = None     # a camera of the model for clips; None: a tracking view (trainer.video)


def is_task_path(env_id: str) -> bool:
    """Whether `env_id` names a task file rather than a gymnasium id."""
    return str(env_id).endswith((".yaml", ".yml"))


def read_task_file(path: str | Path) -> TaskFile:
    try:  # a path from an actor's metadata may name a FIFO or /dev/zero: refused before reading
        path = user_path(path, "task").resolve()
        data = read_yaml_file(path, "task")
    except UserFileError as exc:
        raise TaskError(str(exc)) from None
    try:
        return parse_task(data, path)
    except TaskError as exc:
        raise TaskError(f"task {path}: {exc}") from exc


def read_randomize_file(path: str | Path) -> Randomization | None:
    """The `randomize:` section of a YAML file (`trainer gym --randomize`, sim_node's `randomize`):
    a file of that key alone, or a task file (read and checked whole as one)."""
    try:
        data = read_yaml_file(path, "randomize file")
    except UserFileError as exc:
        raise TaskError(str(exc)) from None
    if not isinstance(data, dict) or "randomize" not in data:
        raise TaskError(f"randomize file {path}: must be a mapping with the key randomize")
    if any(key in data for key in REQUIRED_KEYS):
        return read_task_file(path).randomize  # its own keys checked as a task's
    if set(data) != {"randomize"}:
        unknown = ", ".join(str(k) for k in data if k != "randomize")
        raise TaskError(f"randomize file {path}: unknown key(s) {unknown} (it holds randomize: alone, or is a task file)")
    try:
        return parse_randomize(data["randomize"])
    except RandomizeError as exc:
        raise TaskError(f"randomize file {path}: {exc}") from None


def parse_task(data, path: Path) -> TaskFile:
    if not isinstance(data, dict):
        raise TaskError(f"must be a mapping with the keys {', '.join(REQUIRED_KEYS)}")
    _known_keys("the file", data, REQUIRED_KEYS + OPTIONAL_KEYS)
    missing = [k for k in REQUIRED_KEYS if k not in data]
    if missing:
        raise TaskError(f"missing key(s) {', '.join(missing)} (a task file needs {', '.join(REQUIRED_KEYS)})")
    folder = path.parent
    noise, joints = _reset(data.get("reset"))
    try:
        randomize = parse_randomize(data["randomize"]) if "randomize" in data else None
    except RandomizeError as exc:
        raise TaskError(str(exc)) from None
    return TaskFile(
        path=path, model=_model_path(folder, data["model"]),
        control_period=_positive_number("control_period", data["control_period"]),
        observation=_observation(data["observation"]), actuators=_actuators(data.get("action")),
        reward=_reward_spec(folder, data["reward"]), episode_steps=_whole("episode_steps", data["episode_steps"], 1),
        reset_noise=noise, reset_joints=joints, seed_offset=_whole("seed_offset", data.get("seed_offset", 0), 0),
        randomize=randomize, camera=_camera(data.get("camera")),
    )


def _model_path(folder: Path, value) -> Path:
    if not isinstance(value, str) or not value:
        raise TaskError(f"model: must be the path of an MJCF file, not {value!r}")
    model = (folder / Path(value).expanduser()).resolve()
    if not model.is_file():
        raise TaskError(f"model: no such file {model}")
    return model


def _observation(value) -> tuple[ObservationEntry, ...]:
    if not isinstance(value, list) or not value:
        raise TaskError("observation: must be a non-empty list of {joints: [...], field: position|velocity} "
                        "or {sensors: [...]} entries")
    return tuple(_observation_entry(f"observation[{i}]", entry) for i, entry in enumerate(value))


def _observation_entry(where: str, entry) -> ObservationEntry:
    if not isinstance(entry, dict) or ("joints" in entry) == ("sensors" in entry):
        raise TaskError(f"{where}: must be {{joints: [...], field: position|velocity}} or {{sensors: [...]}}")
    if "sensors" in entry:
        _known_keys(where, entry, ("sensors",))
        return ObservationEntry(sensors=_names(f"{where}.sensors", entry["sensors"]))
    _known_keys(where, entry, ("joints", "field"))
    field = entry.get("field")
    if field not in JOINT_FIELDS:
        raise TaskError(f"{where}.field: must be one of {', '.join(JOINT_FIELDS)}, not {field!r}")
    return ObservationEntry(joints=_names(f"{where}.joints", entry["joints"]), field=field)


def _actuators(value) -> tuple[str, ...] | None:
    if value is None:
        return None
    if not isinstance(value, dict):
        raise TaskError("action: must be {actuators: [...]}")
    _known_keys("action", value, ("actuators",))
    return _names("action.actuators", value.get("actuators"))


def _camera(value) -> str | None:
    if value is None:
        return None
    if not isinstance(value, str) or not value:
        raise TaskError(f"camera: must be the name of a camera of the model, not {value!r}")
    return value


def _reward_spec(folder: Path, value) -> str:
    """The reward's MODULE:FUNCTION, with a file path made absolute (relative to the task file)."""
    if not isinstance(value, str) or ":" not in value:
        raise TaskError(f"reward: give MODULE:FUNCTION or path/file.py:FUNCTION, not {value!r}")
    module, _, function = value.rpartition(":")
    if module.endswith(".py"):
        module = str((folder / Path(module).expanduser()).resolve())
    return f"{module}:{function}"


def _reset(value) -> tuple[float, tuple[tuple[str, float, float], ...]]:
    if value is None:
        return 0.0, ()
    if not isinstance(value, dict):
        raise TaskError("reset: must be {noise: half-width, joints: {name: [low, high]}}")
    _known_keys("reset", value, ("noise", "joints"))
    noise = _number("reset.noise", value.get("noise", 0.0))
    if noise < 0:
        raise TaskError(f"reset.noise: must be >= 0, not {noise:g}")
    ranges = value.get("joints", {})
    if not isinstance(ranges, dict):
        raise TaskError("reset.joints: must map joint names to [low, high]")
    return noise, tuple(_reset_range(str(name), bounds) for name, bounds in ranges.items())


def _reset_range(name: str, bounds) -> tuple[str, float, float]:
    where = f"reset.joints.{name}"
    if not isinstance(bounds, list) or len(bounds) != 2:
        raise TaskError(f"{where}: must be [low, high]")
    low, high = _number(where, bounds[0]), _number(where, bounds[1])
    if low > high:
        raise TaskError(f"{where}: low {low:g} is above high {high:g}")
    return name, low, high


def _names(where: str, value) -> tuple[str, ...]:
    if not isinstance(value, list) or not value or not all(isinstance(n, str) and n for n in value):
        raise TaskError(f"{where}: must be a non-empty list of names")
    if len(set(value)) != len(value):
        raise TaskError(f"{where}: names one twice: {value}")
    return tuple(value)


def _number(where: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise TaskError(f"{where}: must be a finite number, not {value!r}")
    return float(value)


def _positive_number(where: str, value) -> float:
    number = _number(where, value)
    if number <= 0:
        raise TaskError(f"{where}: must be > 0, not {number:g}")
    return number


def _whole(where: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise TaskError(f"{where}: must be a whole number >= {minimum}, not {value!r}")
    return value


def _known_keys(where: str, entry: dict, known: tuple[str, ...]) -> None:
    unknown = [str(k) for k in entry if k not in known]
    if unknown:
        raise TaskError(f"{where}: unknown key(s) {', '.join(unknown)} (the keys are {', '.join(known)})")
