"""sensor_msgs/JointState content for MuJoCo environments: joint names, qpos, qvel.

Only 1-DoF joints (hinge, slide) fit JointState's one-position-per-name layout; free and
ball joints (7/4 qpos entries) are left out rather than reported wrongly.
"""

from __future__ import annotations

import numpy as np


class MujocoJoints:
    def __init__(self, model, data):
        import mujoco

        self.model, self.data = model, data
        scalar = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
        ids = [j for j in range(model.njnt) if int(model.jnt_type[j]) in scalar]
        self.names = [self._joint_name(j) for j in ids]
        self.qpos_addresses = np.array([model.jnt_qposadr[j] for j in ids], dtype=np.intp)
        self.qvel_addresses = np.array([model.jnt_dofadr[j] for j in ids], dtype=np.intp)

    def _joint_name(self, joint_id: int) -> str:
        import mujoco

        return mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_JOINT, joint_id) or f"joint{joint_id}"

    def positions(self) -> list[float]:
        return self.data.qpos[self.qpos_addresses].tolist()

    def velocities(self) -> list[float]:
        return self.data.qvel[self.qvel_addresses].tolist()

    def actuated_joint_names(self) -> list[str]:
        """The joint each actuator drives, in the model's actuator order (the action's order)."""
        import mujoco

        names = []
        for a in range(self.model.nu):
            if int(self.model.actuator_trntype[a]) != int(mujoco.mjtTrn.mjTRN_JOINT):
                names.append(f"actuator{a}")  # a tendon or site actuator: no joint to name
            else:
                names.append(self._joint_name(int(self.model.actuator_trnid[a, 0])))
        return names

    @classmethod
    def of_env(cls, env) -> "MujocoJoints | None":
        base = env.unwrapped
        model, data = getattr(base, "model", None), getattr(base, "data", None)
        if model is None or data is None or not hasattr(model, "njnt"):
            return None
        return cls(model, data)
