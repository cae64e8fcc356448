"""A task file's names resolved in its compiled model: where each observation value is read
(qpos, qvel or sensordata addresses), which actuators the action drives and their bounds,
and how many model timesteps one action lasts. Every name is checked here, and a wrong one
is a TaskError that lists the names the model has."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from ddpg_ros.task.task_file import TaskError, TaskFile

SCALAR_JOINTS = {int(mujoco.mjtJoint.mjJNT_HINGE): "hinge", int(mujoco.mjtJoint.mjJNT_SLIDE): "slide"}
JOINT_TYPES = {int(mujoco.mjtJoint.mjJNT_FREE): "free", int(mujoco.mjtJoint.mjJNT_BALL): "ball", **SCALAR_JOINTS}
FRAME_SKIP_TOLERANCE = 1e-6  # of a timestep: 0.086 / 0.002 is 42.99999999999999 in floating point


@dataclass(frozen=True)
class ObservationPart:
    """One observation entry in the model: `size` values read from `source` at `addresses`."""
    label: str                   # what check-task prints: "joints position", "sensor cart_accel"
    names: tuple[str, ...]
    source: str                  # qpos | qvel | sensordata
    addresses: np.ndarray
    sizes: tuple[int, ...]       # values per name: 1 for a joint, its dim for a sensor

    @property
    def size(self) -> int:
        return len(self.addresses)

    def by_name(self) -> dict[str, np.ndarray]:
        """Each name's addresses (a sensor's values, which sim_node publishes on sensors/<name>)."""
        return dict(zip(self.names, np.split(self.addresses, np.cumsum(self.sizes)[:-1])))


@dataclass(frozen=True)
class TaskLayout:
    observation: tuple[ObservationPart, ...]
    actuator_ids: np.ndarray      # the action's actuators, in action order
    actuator_names: tuple[str, ...]
    low: np.ndarray
    high: np.ndarray
    frame_skip: int
    reset_joints: tuple[tuple[int, float, float], ...]   # (qpos address, low, high)
    camera: int | None = None     # the `camera:` the clips are rendered through; None: the default view

    @property
    def obs_dim(self) -> int:
        return sum(part.size for part in self.observation)

    def observe(self, data: mujoco.MjData) -> np.ndarray:
        fields = {"qpos": data.qpos, "qvel": data.qvel, "sensordata": data.sensordata}
        return np.concatenate([fields[part.source][part.addresses] for part in self.observation])


def compile_model(task: TaskFile) -> mujoco.MjModel:
    """The task's model, compiled; MuJoCo's own message (with its element and line) if it fails."""
    try:
        return mujoco.MjModel.from_xml_path(str(task.model))
    except ValueError as exc:  # MuJoCo's compiler and XML parser raise ValueError with the reason
        reason = " / ".join(line.strip() for line in str(exc).splitlines() if line.strip())
        raise TaskError(f"task {task.path}: model {task.model}: {reason}") from exc


def resolve(task: TaskFile, model: mujoco.MjModel) -> TaskLayout:
    """The task's layout in `model`; a TaskError naming the task file and the key otherwise."""
    try:
        return _resolve(task, model)
    except TaskError as exc:
        raise TaskError(f"task {task.path}: {exc}") from exc


def _resolve(task: TaskFile, model: mujoco.MjModel) -> TaskLayout:
    actuator_ids = _actuators(task, model)
    low, high = _bounds(model, actuator_ids)
    return TaskLayout(
        observation=tuple(_part(f"observation[{i}]", entry, model) for i, entry in enumerate(task.observation)),
        actuator_ids=actuator_ids, actuator_names=tuple(_name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, a)
                                                        for a in actuator_ids),
        low=low, high=high, frame_skip=_frame_skip(task.control_period, model.opt.timestep),
        reset_joints=tuple((int(model.jnt_qposadr[_scalar_joint("reset.joints", name, model)]), low_, high_)
                           for name, low_, high_ in task.reset_joints),
        camera=None if task.camera is None else _id(model, mujoco.mjtObj.mjOBJ_CAMERA, "camera", task.camera),
    )


def _part(where: str, entry, model: mujoco.MjModel) -> ObservationPart:
    if entry.sensors:
        ids = [_id(model, mujoco.mjtObj.mjOBJ_SENSOR, f"{where}.sensors", n) for n in entry.sensors]
        addresses = np.concatenate([np.arange(model.sensor_adr[s], model.sensor_adr[s] + model.sensor_dim[s])
                                    for s in ids])
        return ObservationPart("sensors", entry.sensors, "sensordata", addresses.astype(np.intp),
                               tuple(int(model.sensor_dim[s]) for s in ids))
    ids = [_scalar_joint(f"{where}.joints", n, model) for n in entry.joints]
    table, source = (model.jnt_qposadr, "qpos") if entry.field == "position" else (model.jnt_dofadr, "qvel")
    return ObservationPart(f"joints {entry.field}", entry.joints, source, np.array([table[j] for j in ids], np.intp),
                           (1,) * len(ids))


def _scalar_joint(where: str, name: str, model: mujoco.MjModel) -> int:
    joint = _id(model, mujoco.mjtObj.mjOBJ_JOINT, where, name)
    kind = int(model.jnt_type[joint])
    if kind not in SCALAR_JOINTS:
        raise TaskError(f"{where}: {name} is a {JOINT_TYPES[kind]} joint; sensor_msgs/JointState carries one "
                        "position and velocity per name, so only hinge and slide joints can be named here "
                        "(observe a free or ball joint's body through a sensor: framepos, framequat, ...)")
    return joint


def _actuators(task: TaskFile, model: mujoco.MjModel) -> np.ndarray:
    if model.nu == 0:
        raise TaskError(f"model {task.model}: has no actuators, so there is nothing to act on")
    if task.actuators is None:
        return np.arange(model.nu, dtype=np.intp)
    return np.array([_id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, "action.actuators", n) for n in task.actuators],
                    dtype=np.intp)


def _bounds(model: mujoco.MjModel, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    for a in ids:
        low, high = model.actuator_ctrlrange[a]
        if not model.actuator_ctrllimited[a] or not low < high:
            raise TaskError(f"action.actuators: {_name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, a)} has no ctrlrange; "
                            "DDPG's tanh actor needs bounds: give it ctrlrange=\"low high\" in the MJCF")
    return model.actuator_ctrlrange[ids, 0].copy(), model.actuator_ctrlrange[ids, 1].copy()


def _frame_skip(control_period: float, timestep: float) -> int:
    steps = control_period / timestep
    if round(steps) < 1 or abs(steps - round(steps)) > FRAME_SKIP_TOLERANCE:
        raise TaskError(f"control_period: {control_period:g} s is not a whole number of the model's timesteps "
                        f"({timestep:g} s; {steps:.4g} of them): try {max(round(steps), 1) * timestep:g}")
    return int(round(steps))


def _id(model: mujoco.MjModel, kind, where: str, name: str) -> int:
    found = mujoco.mj_name2id(model, kind, name)
    if found < 0:
        count = {mujoco.mjtObj.mjOBJ_JOINT: model.njnt, mujoco.mjtObj.mjOBJ_SENSOR: model.nsensor,
                 mujoco.mjtObj.mjOBJ_ACTUATOR: model.nu, mujoco.mjtObj.mjOBJ_CAMERA: model.ncam}[kind]
        names = [_name(model, kind, i) for i in range(count)]
        kind_name = kind.name.removeprefix("mjOBJ_").lower()
        raise TaskError(f"{where}: the model has no {kind_name} {name!r} (its {kind_name}s: "
                        f"{', '.join(names) or 'none'})")
    return found


def _name(model: mujoco.MjModel, kind, index: int) -> str:
    return mujoco.mj_id2name(model, kind, int(index)) or f"#{index} (unnamed)"
