"""package.xml: every ROS package and rosdep key the code imports is declared, in the right kind.

`rosdep install --from-paths src` installs what package.xml names, so an import missing
from it is a node that fails on a fresh ROS install. Runtime imports (the package, the
node executables, the launch file) need an ``exec_depend`` or ``depend``; test imports at
least a ``test_depend``. msg_defs' CMake packages need their build dependencies.
"""

from __future__ import annotations

import ast
import re
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

#: Python modules that are not ROS packages -> their rosdep key (rosdistro's rosdep/python.yaml).
ROSDEP_KEYS = {"numpy": "python3-numpy", "scipy": "python3-scipy", "yaml": "python3-yaml",
               "matplotlib": "python3-matplotlib", "filelock": "python3-filelock", "pytest": "python3-pytest",
               "tqdm": "python3-tqdm", "aiohttp": "python3-aiohttp"}
#: Imported, but with no rosdep key: installed with pip (docs/install.md says how).
PIP_ONLY = {"jax": "jax", "mcap": "mcap", "mcap_ros2": "mcap-ros2-support", "ray": "ray"}  # module -> pip name
RUNTIME_KINDS = {"depend", "exec_depend"}
INTERNAL = {"ros2_pilco", "tests"}


def imports(path: Path) -> set[str]:
    """Top-level names of every absolute import in a Python file (inside functions too)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def third_party(files: list[Path]) -> dict[str, list[str]]:
    """Imported module -> the files importing it, for modules outside the stdlib and the project."""
    found: dict[str, list[str]] = {}
    for f in files:
        for name in imports(f):
            if name not in sys.stdlib_module_names and name not in INTERNAL:
                found.setdefault(name, []).append(str(f.relative_to(ROOT)))
    return found


def dependencies(package_xml: Path) -> dict[str, set[str]]:
    """Dependency kind (exec_depend, test_depend, ...) -> the names declared with it."""
    deps: dict[str, set[str]] = {}
    for el in ET.parse(package_xml).getroot():
        if el.tag.endswith("depend"):
            deps.setdefault(el.tag, set()).add((el.text or "").strip())
    return deps


def key_of(module: str) -> str:
    return ROSDEP_KEYS.get(module, module)  # a ROS package's Python module has the package's name


def runtime_files() -> list[Path]:
    return [*sorted((ROOT / "ros2_pilco").rglob("*.py")), *sorted((ROOT / "launch").glob("*.py")),
            *sorted((ROOT / "resource" / "nodes").iterdir())]


def test_every_runtime_import_has_an_exec_depend():
    deps = dependencies(ROOT / "package.xml")
    runtime = set().union(*(deps.get(k, set()) for k in RUNTIME_KINDS))
    found = third_party(runtime_files())
    assert "rclpy" in found and "ros2_pilco_msgs" in found  # the scan sees the nodes
    missing = {m: files[:3] for m, files in found.items() if m not in PIP_ONLY and key_of(m) not in runtime}
    # a key declared only as a build or test dependency is not installed for `ros2 run`
    kinds = {m: sorted(k for k, names in deps.items() if key_of(m) in names) for m in missing}
    assert not missing, (f"imported at run time but not an exec_depend in package.xml: {missing}; "
                         f"declared only as: {kinds}")


def test_every_test_import_is_declared_and_no_dependency_is_unused():
    deps = dependencies(ROOT / "package.xml")
    declared = set().union(*deps.values())
    test_imports = third_party(sorted((ROOT / "tests").rglob("*.py")))
    missing = {m: f[:3] for m, f in test_imports.items() if m not in PIP_ONLY and key_of(m) not in declared}
    assert not missing, f"imported by the tests but not in package.xml: {missing}"
    used = {key_of(m) for m in third_party(runtime_files())} | {key_of(m) for m in test_imports}
    unused = declared - used
    assert not unused, f"package.xml declares dependencies nothing imports: {sorted(unused)}"


def test_pip_only_imports_are_documented():
    text = (ROOT / "docs" / "install.md").read_text()
    for module, name in PIP_ONLY.items():
        assert re.search(rf"pip install[^\n]*[\s\"]{re.escape(name)}\b", text), \
            f"docs/install.md: how to install {name}"


def test_the_interface_package_declares_what_its_cmake_finds():
    cmake = (ROOT / "msg_defs" / "CMakeLists.txt").read_text()
    cmake = re.sub(r"#[^\n]*", "", cmake)
    found = set(re.findall(r"find_package\(\s*(\w+)", cmake)) - {"Python3"}  # Python3: from CMake itself
    deps = dependencies(ROOT / "msg_defs" / "package.xml")
    build = deps.get("buildtool_depend", set()) | deps.get("build_depend", set()) | deps.get("depend", set())
    assert found <= build, f"msg_defs finds {sorted(found - build)} without declaring them"
    m = re.search(r"DEPENDENCIES([^)]*)\)", cmake)
    interface_deps = set(m.group(1).split()) if m else set()
    assert interface_deps <= deps.get("depend", set()), \
        f"interfaces depend on {sorted(interface_deps - deps.get('depend', set()))}: declare them with <depend>"
    assert "rosidl_default_runtime" in deps.get("exec_depend", set())
    root = ET.parse(ROOT / "msg_defs" / "package.xml").getroot()
    assert root.findtext("member_of_group") == "rosidl_interface_packages"
    assert root.findtext("export/build_type") == "ament_cmake"
