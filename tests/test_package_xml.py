"""ros_package/package.xml declares every ROS package the installed code imports, so that
`rosdep install --from-paths ros_package` brings all of them: every import of the Python
packages setup.py installs and of the launch files (lazy ones inside functions included), and
every message type the code or the installed examples name as 'pkg/msg/Type' (imported by
name at run time, as interface files do)."""

from __future__ import annotations

import ast
import os
import re
import sys
import tomllib
import xml.etree.ElementTree as ElementTree
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TYPE_NAME = re.compile(r"\b([a-z][a-z0-9_]*)/(?:msg|srv|action)/[A-Z]\w*")
# ROS packages of launch and tooling that this venv's ROS wheels leave out (launch files import
# them under ros2 launch only); the rest are found in the ament index of the ROS install.
ROS_PACKAGES_OUTSIDE_THE_VENV = {"launch", "launch_ros", "launch_testing", "launch_testing_ros", "launch_xml",
                                 "launch_yaml", "ros2cli", "rosbag2_py", "tf2_ros", "message_filters"}


def installed_python_files() -> list[Path]:
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    tops = {name.split(".")[0].rstrip("*") for name in pyproject["tool"]["setuptools"]["packages"]["find"]["include"]}
    files = [path for top in sorted(tops) for path in (ROOT / top).rglob("*.py")]
    return files + sorted((ROOT / "launch").glob("*.py"))


def ament_packages() -> set[str]:
    """The packages in the ament index of this Python's prefix and of AMENT_PREFIX_PATH."""
    prefixes = [Path(sys.prefix), *map(Path, filter(None, os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)))]
    index = [prefix / "share" / "ament_index" / "resource_index" / "packages" for prefix in prefixes]
    return {entry.name for folder in index if folder.is_dir() for entry in folder.iterdir()}


def names_used(path: Path) -> set[str]:
    """Top-level modules `path` imports, and the packages of the message types it names."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            names.add(node.module.split(".")[0])
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            names |= set(TYPE_NAME.findall(node.value))
    return names


def ros_packages_used() -> dict[str, set[str]]:
    """Each ROS package the installed code uses -> the files that use it (this package aside)."""
    ros = (ament_packages() | ROS_PACKAGES_OUTSIDE_THE_VENV) - {"ddpg_ros"}
    used: dict[str, set[str]] = {}
    for path in installed_python_files():
        for name in names_used(path) & ros:
            used.setdefault(name, set()).add(str(path.relative_to(ROOT)))
    for path in sorted((ROOT / "examples").rglob("*.yaml")):
        for name in set(TYPE_NAME.findall(path.read_text())) & ros:
            used.setdefault(name, set()).add(str(path.relative_to(ROOT)))
    return used


def test_the_ament_index_is_found():
    # Without it only the fixed list above would be checked, and the test could not fail on a msg package.
    assert {"rclpy", "std_msgs", "sensor_msgs"} <= ament_packages()


def test_every_ros_package_the_code_uses_is_an_exec_depend():
    declared = {element.text for element in ElementTree.parse(ROOT / "ros_package" / "package.xml").getroot()
                if element.tag in ("exec_depend", "depend")}
    undeclared = {name: sorted(files) for name, files in ros_packages_used().items() if name not in declared}
    assert not undeclared, f"not an exec_depend of ros_package/package.xml: {undeclared}"
