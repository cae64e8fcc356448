"""`sim_node` (the console script) and `python -m sim_node`: ddpg_ros.ros.node_start runs
sim_node.node, a stop during its imports a quiet exit 0."""

import sys

from ddpg_ros.ros.node_start import run_program


def main() -> int:
    return run_program("sim_node")


if __name__ == "__main__":
    sys.exit(main())
