"""The layout docs/architecture.md describes: which layer may import what, where programs live,
functions short enough to read whole."""

from __future__ import annotations

import ast
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROGRAMS = ("sim_node", "policy_node", "recorder", "launcher", "latency", "demo", "trainer")
MAX_FUNCTION_LINES = 60


def _imported_after(statement: str) -> set[str]:
    """Top-level packages in sys.modules after `statement`, in a fresh interpreter."""
    code = f"import sys\n{statement}\nprint(' '.join(sorted({{m.split('.')[0] for m in sys.modules}})))"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    return set(out.stdout.split())


@pytest.mark.parametrize("statement, forbidden", [
    ("import ddpg_ros.bags", {"torch", "rclpy"}),          # bags tools run without either
    ("import ddpg_ros.errors, ddpg_ros.atomic, ddpg_ros.processes, ddpg_ros.run_files, ddpg_ros.ddpg.config, "
     "ddpg_ros.envs, ddpg_ros.perturbation, ddpg_ros.ros.names, ddpg_ros.ros.stats, ddpg_ros.ros.discovery, ddpg_ros.ros.scheduling",
     {"torch", "rclpy"}),                                    # the lowest layer
    ("import ddpg_ros.ddpg.agent, ddpg_ros.ddpg.checkpoint, trainer.cli", {"rclpy"}),  # training needs no ROS
    ("import ddpg_ros.ros.interface_file, ddpg_ros.ros.env_interface, ddpg_ros.ros.standard_messages",
     {"torch", "rclpy"}),                                    # trainer interface, trainer bags --interface
    ("import sim_node.node", {"torch"}),                     # the sim writes its files without torch
    ("import ddpg_ros.ros.launch_description, launcher.cli, ddpg_ros.processes", {"rclpy", "torch"}),
])
def test_layers_import_only_what_they_may(statement, forbidden):
    assert not _imported_after(statement) & forbidden


def test_console_scripts_point_into_program_folders_only():
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    for name, target in scripts.items():
        package = target.split(":")[0].split(".")[0]
        assert package in PROGRAMS, f"console script {name} points into {package}/, not a program folder"
        assert (ROOT / package / "__init__.py").is_file()
    for program in PROGRAMS:  # `python -m PROGRAM` runs what the console script runs
        assert (ROOT / program / "__main__.py").is_file(), program


def test_no_function_is_longer_than_a_screen():
    long = []
    for folder in ("ddpg_ros", *PROGRAMS):
        for path in sorted((ROOT / folder).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    lines = node.end_lineno - node.lineno + 1
                    if lines > MAX_FUNCTION_LINES:
                        long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({lines} lines)")
    assert not long, "split these by step:\n" + "\n".join(long)
