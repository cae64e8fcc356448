"""`recorder` (the console script) and `python -m recorder`: ddpg_ros.ros.node_start runs
recorder.node, a stop during its imports a quiet exit 0."""

import sys

from ddpg_ros.ros.node_start import run_program


def main() -> int:
    return run_program("recorder")


if __name__ == "__main__":
    sys.exit(main())
