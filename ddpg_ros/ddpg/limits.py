"""How large an actor from anyone may be (no torch): what a checkpoint's metadata may ask for
before anything is built from it, and how many bytes a checkpoint file may hold.

A policy can come over DDS from anyone on the domain, and its metadata says what to build: a
1 kB message with `hidden: [100000, 100000]` asks for 4e10 weights (160 GB). Each limit is far
beyond what a robot's MLP actor needs, so a real actor never meets one.
"""

from __future__ import annotations

# A policy file (actor.safetensors, or a Policy message's data): policy_node's max_actor_bytes
# default too. The paper's 400-300 actor on HalfCheetah is 0.5 MB, so this is 30 of it.
MAX_POLICY_BYTES = 16 * 1024 * 1024
# Every weight of an actor is a float32 in the file, so more than this cannot fit in one.
MAX_ACTOR_PARAMETERS = MAX_POLICY_BYTES // 4
# A training file (checkpoint.safetensors) holds up to six networks of about the actor's size
# (actor, critic, TD3's twin, and a target of each) and Adam's two moments of the three trained:
# 12 actors' worth at most, with room.
MAX_TRAINING_BYTES = 16 * MAX_POLICY_BYTES

# Humanoid-v5 observes 348 values and a 1080-beam lidar scan 1080; a humanoid has 17 actuators,
# a dexterous hand 20 to 30.
MAX_OBS_DIM = 65_536
MAX_ACT_DIM = 1_024
# The paper's actor has 2 hidden layers of 400 and 300 units, CleanRL's and SB3's 2 of 256.
MAX_HIDDEN_LAYERS = 16
MAX_HIDDEN_WIDTH = 16_384
# A gymnasium id is a few dozen characters; a task file's path at most PATH_MAX (4096).
MAX_ENV_ID_CHARS = 4096
