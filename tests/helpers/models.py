"""A MuJoCo model as bytes (mj_saveModel's MJB), to say it is another model's to the byte: the
randomised and scaled models' restore checks."""

from __future__ import annotations

import mujoco
import numpy as np


def model_bytes(model: mujoco.MjModel) -> bytes:
    buffer = np.zeros(mujoco.mj_sizeModel(model), dtype=np.uint8)
    mujoco.mj_saveModel(model, None, buffer)
    return buffer.tobytes()
