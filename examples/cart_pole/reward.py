"""The cart-pole example's reward: one function for `trainer gym --env task.yaml` and for
`trainer bags --interface ... --reward reward.py:balance` on the robot's own logs.

obs and next_obs are the task's observation: cart position, pole angle, their velocities,
then the gyro at the pole's tip (3 values); action is the motor command in [-1, 1].
"""

import math

import numpy as np

FALLEN_ANGLE = 0.6   # rad: past this the pole cannot be caught with the motor's 15 N
RAIL_END = 1.9       # m: the rail's stops are at +-2


def balance(obs, action, next_obs):
    """Up to 1 per step for an upright pole near the middle; the episode ends when it falls."""
    position, angle = float(next_obs[0]), float(next_obs[1])
    fallen = abs(angle) > FALLEN_ANGLE or abs(position) > RAIL_END
    reward = math.cos(angle) - 0.1 * position ** 2 - 0.01 * float(np.sum(np.square(action)))
    return reward, fallen
