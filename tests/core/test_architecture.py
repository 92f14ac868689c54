"""The core's shape: no ROS anywhere under ``ros2_pilco/core``, sub-packages that show its parts,
and no function too long to read."""

from __future__ import annotations

import ast
from pathlib import Path

CORE = Path(__file__).resolve().parents[2] / "ros2_pilco" / "core"
ROS_PACKAGES = ("rclpy", "rosidl", "rcl_interfaces", "std_msgs", "sensor_msgs", "std_srvs", "diagnostic_msgs",
                "builtin_interfaces", "action_msgs", "rosgraph_msgs", "ament_index_python", "launch", "launch_ros",
                "ros2_pilco_msgs", "ros2_pilco.nodes")
PARTS = {"gp", "prediction", "policy", "apilco", "sim", "config", "storage", "learning"}
MAX_FUNCTION_LINES = 60


def _modules():
    return sorted(p for p in CORE.rglob("*.py"))


def _imports(tree: ast.AST):
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module


def test_no_module_under_core_imports_ros():
    found = [(p.relative_to(CORE), name) for p in _modules() for name in _imports(ast.parse(p.read_text()))
             if any(name == r or name.startswith(r + ".") for r in ROS_PACKAGES)]
    assert not found, f"ROS imports in the pure core: {found}"


def test_the_core_is_split_into_sub_packages_that_name_its_parts():
    packages = {p.name for p in CORE.iterdir() if (p / "__init__.py").exists()}
    assert PARTS <= packages, PARTS - packages
    loose = sorted(p.name for p in CORE.glob("*.py") if p.name != "__init__.py")
    assert loose == ["backend.py", "types.py"], loose  # shared numerics plumbing only


def test_no_function_in_the_core_is_longer_than_a_screen_of_code():
    long = []
    for p in _modules():
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                body = node.body[1:] if ast.get_docstring(node) is not None and len(node.body) > 1 else node.body
                n = node.end_lineno - body[0].lineno + 1  # the code, not its docstring
                if n > MAX_FUNCTION_LINES:
                    long.append(f"{p.relative_to(CORE)}:{node.lineno} {node.name} ({n} lines)")
    assert not long, long
