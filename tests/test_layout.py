"""The layout docs/architecture.md describes: which layer may import what, where programs live,
functions and classes short enough to read whole, no import circle."""

from __future__ import annotations

import ast
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROGRAMS = ("sim_node", "policy_node", "recorder", "launcher", "latency", "demo", "trainer")
MAX_FUNCTION_LINES = 50
MAX_CLASS_LINES = 220
# Each node's logic without rclpy (docs/architecture.md, "Each node: a core without rclpy").
CORES = ("sim_node.loop", "policy_node.actor_keeper", "policy_node.responder",
         "sim_node.parameters", "policy_node.parameters", "recorder.parameters")
CODE_FOLDERS = ("ddpg_ros", *PROGRAMS, "tests", "benchmarks")


def _imported_after(statement: str) -> set[str]:
    """Top-level packages in sys.modules after `statement`, in a fresh interpreter."""
    code = f"import sys\n{statement}\nprint(' '.join(sorted({{m.split('.')[0] for m in sys.modules}})))"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    return set(out.stdout.split())


@pytest.mark.parametrize("statement, forbidden", [
    ("import ddpg_ros.bags", {"torch", "rclpy"}),          # bags tools run without either
    ("import ddpg_ros.signing, ddpg_ros.user_files", {"torch", "rclpy"}),  # the trainer's keys, every node's files
    ("import ddpg_ros.ddpg.limits, ddpg_ros.ddpg.safetensors_header", {"torch", "rclpy"}),  # checked before torch builds
    ("import ddpg_ros.errors, ddpg_ros.atomic, ddpg_ros.processes, ddpg_ros.run_files, ddpg_ros.ddpg.config, "
     "ddpg_ros.envs, ddpg_ros.perturbation, ddpg_ros.parameter_spec, ddpg_ros.ros.names, ddpg_ros.ros.stats, "
     "ddpg_ros.ros.discovery, ddpg_ros.ros.scheduling",
     {"torch", "rclpy"}),                                    # the lowest layer
    ("import ddpg_ros.ddpg.agent, ddpg_ros.ddpg.checkpoint, trainer.cli", {"rclpy"}),  # training needs no ROS
    ("import ddpg_ros.interface.file, ddpg_ros.interface.for_env, ddpg_ros.interface.messages",
     {"torch", "rclpy"}),                                    # trainer interface, trainer bags --interface
    ("import sim_node.node", {"torch"}),                     # the sim writes its files without torch
    ("import sim_node.loop", {"rclpy", "torch"}),           # the sim's loop, driven in-process
    ("import policy_node.actor_keeper, policy_node.responder", {"rclpy"}),  # the policy's core, driven in-process
    ("import sim_node.parameters, policy_node.parameters, recorder.parameters", {"rclpy", "torch"}),  # the cores' types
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


def _python_files(*folders: str) -> list[Path]:
    return [path for folder in folders for path in sorted((ROOT / folder).rglob("*.py"))]


def _longer_than(kinds: tuple[type, ...], limit: int, folders: tuple[str, ...]) -> list[str]:
    """`path:line name (n lines)` for each definition of `kinds` in `folders` over `limit` lines."""
    long = []
    for path in _python_files(*folders):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, kinds):
                lines = node.end_lineno - node.lineno + 1
                if lines > limit:
                    long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({lines} lines)")
    return long


def test_no_function_is_longer_than_a_screen():
    long = _longer_than((ast.FunctionDef, ast.AsyncFunctionDef), MAX_FUNCTION_LINES, CODE_FOLDERS)
    assert not long, "split these by step:\n" + "\n".join(long)


def test_no_class_is_longer_than_220_lines():
    long = _longer_than((ast.ClassDef,), MAX_CLASS_LINES, CODE_FOLDERS)
    assert not long, "give these a core or helpers of their own:\n" + "\n".join(long)


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, modules: set[str]) -> set[str]:
    """The first-party modules `path` imports, at its top or inside a function; not under
    `if TYPE_CHECKING:` (never run). A name resolves to the deepest module it names
    (`from ddpg_ros.ddpg import agent` -> ddpg_ros.ddpg.agent)."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    targets = []
    pending = list(ast.parse(path.read_text()).body)
    while pending:
        node = pending.pop()
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            continue
        if isinstance(node, ast.Import):
            targets += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the package, one level up per dot after the first
                kept = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(kept + ([node.module] if node.module else []))
            targets += [f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base for alias in node.names]
        pending += ast.iter_child_nodes(node)
    imported = set()
    for target in targets:
        while target and target not in modules:
            target = target.rpartition(".")[0]
        if target and target != name:
            imported.add(target)
    return imported


def _library_graph() -> dict[str, set[str]]:
    paths = {_module_name(path): path for path in _python_files("ddpg_ros", *PROGRAMS)}
    return {name: _imports(path, set(paths)) for name, path in paths.items()}


def test_no_two_library_subpackages_import_each_other_both_ways():
    """`ddpg_ros.ros` and `ddpg_ros.task` once did (the interface code went back and forth)."""
    def part(module: str) -> str:  # ddpg_ros.interface.file -> ddpg_ros.interface; ddpg_ros.envs stays
        return ".".join(module.split(".")[:2])

    edges = {(part(name), part(target)) for name, targets in _library_graph().items() if name.startswith("ddpg_ros.")
             for target in targets if target.startswith("ddpg_ros.")}
    both_ways = sorted(f"{a} <-> {b}" for a, b in edges if a < b and (b, a) in edges)
    assert not both_ways, "these subpackages import each other:\n" + "\n".join(both_ways)


def _imports_rclpy(path: Path) -> bool:
    """Whether `path` imports rclpy anywhere, a function's lazy import included."""
    for node in ast.walk(ast.parse(path.read_text())):
        names = ([alias.name for alias in node.names] if isinstance(node, ast.Import)
                 else [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else [])
        if any(name.split(".")[0] == "rclpy" for name in names):
            return True
    return False


def test_no_library_module_the_cores_import_imports_rclpy():
    """Every library module a core reaches through its imports, lazy ones too: stricter than
    importing the core (test_layers_import_only_what_they_may), which runs no function. (The
    recorder's namespace check imports rclpy's own validator when a node checks a value.)"""
    graph = _library_graph()
    paths = {_module_name(path): path for path in _python_files("ddpg_ros", *PROGRAMS)}
    reached, pending = set(), list(CORES)
    while pending:
        module = pending.pop()
        if module not in reached:
            reached.add(module)
            pending += graph[module]
    assert set(CORES) <= set(paths), set(CORES) - set(paths)
    library = sorted(m for m in reached if m.startswith("ddpg_ros."))
    assert library, "the cores import no library module: the graph is not read right"
    assert not [m for m in library if _imports_rclpy(paths[m])], "the cores reach rclpy through these"


def test_no_first_party_modules_import_each_other_in_a_circle():
    """The graph of imports among the library and the programs has no circle.

    Imports inside functions count too: one there cannot meet a half-initialised module, but
    it is the usual way round a circle rather than out of it (node_main imported parameters
    inside print_usage while parameters imported ConfigError from node_main)."""
    graph = _library_graph()
    circles, state = [], {}  # state: 1 while on the depth-first path, 2 when done

    def visit(name: str, path: list[str]) -> None:
        state[name] = 1
        for target in sorted(graph[name]):
            if state.get(target) == 1:
                circles.append(" -> ".join(path[path.index(target):] + [name, target]))
            elif target not in state:
                visit(target, path + [name])
        state[name] = 2

    for name in sorted(graph):
        if name not in state:
            visit(name, [])
    assert not circles, "these import each other:\n" + "\n".join(circles)
