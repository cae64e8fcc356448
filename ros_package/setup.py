"""ddpg_ros as an ament_python package, for `colcon build` in a ROS 2 workspace.

The code, the executables and the version are the repository root's (pyproject.toml, read
here so they are written down once); this adds what colcon's ament_python layout needs: the
ament index marker, package.xml and the launch files under share/ddpg_ros, and the
executables under lib/ddpg_ros (setup.cfg), where `ros2 run` and `ros2 launch` look. Python
dependencies (torch, mujoco, gymnasium, ...) are pip's to install, as for any ROS package
that needs them; `make setup` does it for a checkout.
"""

import tomllib
from pathlib import Path

from setuptools import find_packages, setup

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
PROJECT = PYPROJECT["project"]
PACKAGES = PYPROJECT["tool"]["setuptools"]["packages"]["find"]["include"]  # the library and each program
PACKAGE = "ddpg_ros"


setup(
    name=PACKAGE,
    version=PROJECT["version"],
    description=PROJECT["description"],
    license=PROJECT["license"],
    package_dir={"": ".."},
    packages=find_packages(str(ROOT), include=PACKAGES),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/launch",
         sorted(f"../launch/{p.name}" for p in (ROOT / "launch").iterdir() if p.suffix in (".py", ".yaml"))),
        *((f"share/{PACKAGE}/examples/{example.name}", sorted(f"../examples/{example.name}/{p.name}"
                                                             for p in example.iterdir() if p.is_file()))
          for example in sorted((ROOT / "examples").iterdir()) if example.is_dir()),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    entry_points={"console_scripts": [f"{name} = {target}" for name, target in PROJECT["scripts"].items()]},
)
