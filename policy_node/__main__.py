"""`policy_node` (the console script) and `python -m policy_node`: ddpg_ros.ros.node_start runs
policy_node.node, a stop during its imports a quiet exit 0."""

import sys

from ddpg_ros.ros.node_start import run_program


def main() -> int:
    return run_program("policy_node")


if __name__ == "__main__":
    sys.exit(main())
