"""sensor_msgs/JointState content for MuJoCo environments: joint names, qpos, qvel.

Only 1-DoF joints (hinge, slide) fit JointState's one-position-per-name layout; free and
ball joints (7/4 qpos entries) are left out rather than reported wrongly.
"""

from __future__ import annotations

import numpy as np


class MujocoJoints:
    def __init__(self, model, data):
        import mujoco

        self.data = data
        scalar = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
        ids = [j for j in range(model.njnt) if int(model.jnt_type[j]) in scalar]
        self.names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) or f"joint{j}" for j in ids]
        self._qpos = np.array([model.jnt_qposadr[j] for j in ids], dtype=np.intp)
        self._qvel = np.array([model.jnt_dofadr[j] for j in ids], dtype=np.intp)

    def positions(self) -> list[float]:
        return self.data.qpos[self._qpos].tolist()

    def velocities(self) -> list[float]:
        return self.data.qvel[self._qvel].tolist()

    @classmethod
    def of_env(cls, env) -> "MujocoJoints | None":
        base = env.unwrapped
        model, data = getattr(base, "model", None), getattr(base, "data", None)
        if model is None or data is None or not hasattr(model, "njnt"):
            return None
        return cls(model, data)
