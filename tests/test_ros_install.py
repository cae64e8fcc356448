"""The install layout: the message package, the ament index, `ros2 run`-style lookup, setup.bash."""

from __future__ import annotations

import ast
import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

from ddpg_ros.envs import make_env
from helpers.bags_support import MSGS_DIR
from helpers.ros_testing import ROOT, make_checkpoint, read_json

PREFIX = Path(sys.prefix)


def test_messages_follow_the_contract():
    from ddpg_ros_msgs.msg import Action, Observation

    assert Observation.get_fields_and_field_types() == {
        "header": "std_msgs/Header", "episode": "uint32", "step": "uint32",
        "observation": "sequence<float>", "reward": "float", "terminated": "boolean", "truncated": "boolean",
        "fallback_action": "boolean",
    }
    assert Action.get_fields_and_field_types() == {
        "header": "std_msgs/Header", "episode": "uint32", "step": "uint32",
        "action": "sequence<float>", "policy_version": "uint32", "exploratory": "boolean",
    }


def test_message_package_is_installed_with_its_definitions(ament_prefix):
    from ament_index_python.packages import get_package_share_directory

    share = Path(get_package_share_directory("ddpg_ros_msgs"))
    for name in ("Observation", "Action"):
        assert (share / "msg" / f"{name}.msg").read_text() == (MSGS_DIR / f"{name}.msg").read_text()
    assert (share / "package.xml").is_file()


def ros2run_executable_paths(package: str) -> list[str]:
    """What `ros2 run PACKAGE EXE` searches (ros2pkg.api.get_executable_paths, Jazzy)."""
    from ament_index_python.packages import get_package_prefix

    base = os.path.join(get_package_prefix(package), "lib", package)
    paths = []
    for dirpath, dirnames, filenames in os.walk(base):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        for filename in sorted(filenames):
            path = os.path.join(dirpath, filename)
            if os.access(path, os.X_OK):
                paths.append(path)
    return paths


def ros2run_find(package: str, executable: str) -> str:
    matches = [p for p in ros2run_executable_paths(package) if os.path.basename(p) == executable]
    assert len(matches) == 1, f"ros2 run {package} {executable} finds {matches}"
    return matches[0]


@pytest.fixture
def ament_prefix(monkeypatch):
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(PREFIX))


def test_ament_index_knows_ddpg_ros(ament_prefix):
    from ament_index_python.packages import get_package_prefix, get_package_share_directory

    assert Path(get_package_prefix("ddpg_ros")) == PREFIX
    assert (Path(get_package_share_directory("ddpg_ros")) / "package.xml").read_text().count("<name>ddpg_ros</name>") == 1
    found = {os.path.basename(p) for p in ros2run_executable_paths("ddpg_ros")}
    assert {"sim_node", "policy_node", "launcher", "recorder", "trainer"} <= found  # trainer: fleet.launch.py's
    example = Path(get_package_share_directory("ddpg_ros")) / "examples" / "cart_pole" / "task.yaml"
    assert make_env(str(example)).observation_space.shape == (7,)  # the installed task finds its model and reward


def test_nodes_found_like_ros2run_run_the_loop(ament_prefix, tmp_path, ros):
    ckpt = make_checkpoint(tmp_path / "actor.safetensors", "Pendulum-v1")
    policy = ros.node("policy_node", {"checkpoint": str(ckpt)}, executable_path=ros2run_find("ddpg_ros", "policy_node"))
    sim = ros.node("sim_node", {
        "env_id": "Pendulum-v1", "mode": "lockstep", "max_steps": 100, "stats_file": str(tmp_path / "sim.json")},
        executable_path=ros2run_find("ddpg_ros", "sim_node"))
    assert sim.wait(90) == 0, sim.log()
    assert policy.stop() == 0, policy.log()
    stats = read_json(tmp_path / "sim.json")
    assert stats["steps"] == 100 and stats["latency_ms"]["count"] >= 95


def test_setup_bash_activates_the_venv_and_sets_ament_prefix_path():
    setup = ROOT / "setup.bash"
    assert setup.is_file(), "run `make setup` first: it writes setup.bash"
    env = {k: v for k, v in os.environ.items() if k not in ("AMENT_PREFIX_PATH", "VIRTUAL_ENV")}
    script = ("source setup.bash && source setup.bash && python -c 'import sys; print(sys.prefix)' "
              "&& echo $AMENT_PREFIX_PATH && python -c 'from ament_index_python.packages import "
              "get_package_prefix as g; print(g(\"ddpg_ros\"))'")
    out = subprocess.run(["bash", "-c", script], cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    prefix, ament, found = out.stdout.split()
    assert Path(prefix) == PREFIX
    assert ament == str(PREFIX)  # sourcing twice does not repeat it
    assert Path(found) == PREFIX


def ros2launch_find(package: str, file_name: str) -> str:
    """What `ros2 launch PACKAGE FILE` opens (ros2launch.api.get_share_file_path_from_package, Jazzy):
    the one file of that name anywhere under the package's share directory."""
    from ament_index_python.packages import get_package_share_directory

    matches = [os.path.join(d, f) for d, _, files in os.walk(get_package_share_directory(package))
               for f in files if f == file_name]
    assert len(matches) == 1, f"ros2 launch {package} {file_name} finds {matches}"
    return matches[0]


LAUNCH_FILES = ("loop.launch.py", "loop.yaml", "fleet.launch.py", "fleet.yaml")


def package_imports(launch_file: str) -> dict[str, set[str]]:
    """What a launch file imports from ddpg_ros: module -> names."""
    imports: dict[str, set[str]] = {}
    for node in ast.walk(ast.parse((ROOT / "launch" / launch_file).read_text())):
        if isinstance(node, ast.ImportFrom) and node.module.split(".")[0] == "ddpg_ros":
            imports.setdefault(node.module, set()).update(alias.name for alias in node.names)
    return imports


def defined_names(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    return {node.name for node in tree.body if isinstance(node, (ast.FunctionDef, ast.ClassDef))} | {
        target.id for node in tree.body if isinstance(node, ast.Assign) for target in node.targets
        if isinstance(target, ast.Name)}


def test_launch_files_are_installed_in_the_share_directory(ament_prefix):
    for name in LAUNCH_FILES:
        found = Path(ros2launch_find("ddpg_ros", name))
        assert found.parent.name == "launch" and found.read_text() == (ROOT / "launch" / name).read_text()
    # The launch files compile and offer what the README says (running them needs ros2launch).
    for name in ("loop.launch.py", "fleet.launch.py"):
        compile((ROOT / "launch" / name).read_text(), name, "exec")
    source = (ROOT / "launch" / "loop.launch.py").read_text()
    for argument in ("namespace", "env_id", "rate_hz", "mode", "checkpoint", "exploration", "record", "params_file"):
        assert f'"{argument}":' in source
    # fleet.launch.py's arguments are fleet_description's table (its tests) and runs fleet.yaml beside it.
    fleet_source = (ROOT / "launch" / "fleet.launch.py").read_text()
    assert "launch_arguments(_description())" in fleet_source and '"fleet.yaml"' in fleet_source
    # What the launch files import from ddpg_ros is what this install's Python finds: the shared module
    # needs `launch`, so its names are looked for in its source.
    for launch_file in ("loop.launch.py", "fleet.launch.py"):
        for module, names in package_imports(launch_file).items():
            spec = importlib.util.find_spec(module)
            assert spec is not None and names <= defined_names(Path(spec.origin)), (launch_file, module)


def test_colcon_builds_the_package_with_its_launch_files(tmp_path):
    """In a ROS workspace, `colcon build` finds both packages (ros_package/ beside msgs_schema/ddpg_ros_msgs/,
    neither inside the other) and installs ddpg_ros as `ros2 run` and `ros2 launch` expect."""
    src = tmp_path / "ws" / "src" / "ddpg_ros"
    tracked = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    for name in tracked.split():
        (src / name).parent.mkdir(parents=True, exist_ok=True)
        (src / name).write_bytes((ROOT / name).read_bytes())
    colcon = [str(Path(sys.executable).parent / "colcon")]
    listed = subprocess.run([*colcon, "list"], cwd=tmp_path / "ws", capture_output=True, text=True, check=True)
    assert {line.split()[0] for line in listed.stdout.splitlines()} == {"ddpg_ros", "ddpg_ros_msgs"}
    # The message package is already installed in this environment; its CMake build is
    # scripts/build_msgs.sh's to test.
    built = subprocess.run([*colcon, "build", "--packages-ignore", "ddpg_ros_msgs"], cwd=tmp_path / "ws",
                           capture_output=True, text=True, timeout=300)
    assert built.returncode == 0, built.stdout + built.stderr
    prefix = tmp_path / "ws" / "install" / "ddpg_ros"
    for name in (*(f"launch/{f}" for f in LAUNCH_FILES), "examples/cart_pole/task.yaml",
                 "examples/cart_pole/cart_pole.xml", "examples/cart_pole/reward.py"):
        assert (prefix / "share" / "ddpg_ros" / name).read_text() == (ROOT / name).read_text()
    site_packages = next(prefix.glob("lib/python*/site-packages"))
    for launch_file in ("loop.launch.py", "fleet.launch.py"):  # the modules they import, installed too
        for module in package_imports(launch_file):
            path = module.replace(".", "/") + ".py"
            assert (site_packages / path).read_text() == (ROOT / path).read_text(), (launch_file, module)
    assert os.access(prefix / "lib" / "ddpg_ros" / "trainer", os.X_OK)  # fleet.launch.py's learner
    assert (prefix / "share" / "ddpg_ros" / "package.xml").is_file()
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / "ddpg_ros").is_file()
    usage = subprocess.run([str(prefix / "lib" / "ddpg_ros" / "sim_node"), "--help"], capture_output=True, text=True,
                           timeout=60, env={**os.environ, "PYTHONPATH": str(next(prefix.glob("lib/python*/site-packages")))})
    assert usage.returncode == 0 and usage.stdout.startswith("usage: sim_node"), usage.stderr
