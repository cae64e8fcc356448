"""Training entry points: in-process on gymnasium (`trainer gym`), offline from bags (`trainer bags`)."""

import os

# torch's OpenMP threads spin while they wait for each other; a sibling that another process
# (the loop's nodes, a CI neighbour) has taken the core from keeps the others spinning. On this
# 2-core machine beside two busy processes, TD3+BC updates ran at 23/s with spinning threads and
# 63/s with sleeping ones (59/s on one thread); idle, 94 against 93-106 (test_robot_logs' TD3+BC
# run, 1000 updates). Set before torch is imported; a user's own OMP_WAIT_POLICY wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
