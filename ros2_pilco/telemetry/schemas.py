"""Message definitions (``ros2msg``) and QoS descriptions in the form rosbag2's MCAP storage writes.

A schema is the ``.msg`` text of the recorded type followed by the text of every type it uses,
recursively, each dependency once, preceded by a line of 80 ``=`` and ``MSG: <pkg>/<Name>``
(rosbag2's ``message_definition_encoding`` document). Decoders that know nothing of the
package (``mcap-ros2-support``, Foxglove, PlotJuggler) build their deserialisers from it.
The ``.msg`` files are looked up as rosbag2 does, in ``<share>/<pkg>/msg/`` of the ament
index; the interpreter's prefix (the venv, where ``scripts/setup`` installs
ros2_pilco_msgs and the PyPI ROS wheels their share/) is searched after it.
"""

from __future__ import annotations

import os
import re
import sys
from functools import lru_cache
from pathlib import Path
from typing import Any

DELIMITER = "=" * 80 + "\n"
PRIMITIVES = frozenset({"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
                        "int32", "uint32", "int64", "uint64", "string", "wstring"})
# the type of a field: first word of a line, array suffix dropped ("pkg/Name[] x", "string<=5 y")
_FIELD_TYPE = re.compile(r"^\s*([A-Za-z][A-Za-z0-9_/]*)(?:<=\d+)?(?:\[[^\]]*\])?\s+\S", re.M)


class SchemaError(LookupError):
    """No ``.msg`` definition was found for a type (the text names where it was looked for)."""


def split_type(type_name: str) -> tuple[str, str]:
    """'pkg/msg/Name' or 'pkg/Name' -> ('pkg', 'Name')."""
    parts = type_name.split("/")
    if len(parts) == 3 and parts[1] == "msg":
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise SchemaError(f"not a message type name: {type_name!r} (want pkg/msg/Name)")


def share_dirs(package: str) -> list[Path]:
    """Where ``<package>``'s share directory may be: the ament index, then this interpreter's prefix."""
    dirs = []
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

        try:
            dirs.append(Path(get_package_share_directory(package)))
        except (PackageNotFoundError, ValueError, LookupError, OSError):  # OSError: no AMENT_PREFIX_PATH
            pass
    except ImportError:
        pass
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) + [sys.prefix]:
        if prefix:
            dirs.append(Path(prefix) / "share" / package)
    return dirs


@lru_cache(maxsize=None)
def msg_text(package: str, name: str) -> str:
    """The text of ``<package>/msg/<name>.msg``."""
    tried = []
    for d in share_dirs(package):
        path = d / "msg" / f"{name}.msg"
        tried.append(str(path))
        if path.is_file():
            return path.read_text()
    raise SchemaError(f"no definition of {package}/msg/{name}: looked in {', '.join(tried) or 'nowhere'}")


def dependencies(text: str, package: str) -> list[str]:
    """The non-primitive field types of a ``.msg`` text, as sorted 'pkg/Name' (comments and
    constants ignored: constants have primitive types)."""
    deps = set()
    for line in text.splitlines():
        line = line.split("#", 1)[0]
        m = _FIELD_TYPE.match(line)
        if not m:
            continue
        t = m.group(1)
        if t in PRIMITIVES:
            continue
        if t == "Header" and "/" not in t:  # ROS 1 shorthand still found in some packages
            t = "std_msgs/Header"
        deps.add(t if "/" in t else f"{package}/{t}")
    return sorted(deps)


@lru_cache(maxsize=None)
def ros2msg_schema(type_name: str) -> str:
    """The complete ``ros2msg`` definition of ``type_name`` ('pkg/msg/Name'), dependencies
    depth-first in sorted order, each once, as rosbag2 concatenates them."""
    seen: set[str] = set()

    def expand(pkg: str, name: str) -> str:
        text = msg_text(pkg, name)
        out = text
        for dep in dependencies(text, pkg):
            if dep in seen:
                continue
            seen.add(dep)
            dpkg, dname = split_type(dep)
            out += "\n" + DELIMITER + f"MSG: {dep}\n" + expand(dpkg, dname)
        return out

    return expand(*split_type(type_name))


# ------------------------------------------------------------------------------ QoS
_INFINITE_NS = 2**63 - 1


def _duration(d: Any) -> tuple[int, int]:
    ns = int(getattr(d, "nanoseconds", 0) or 0)
    if ns <= 0 or ns >= _INFINITE_NS:
        ns = _INFINITE_NS  # unset / infinite, as rmw reports RMW_DURATION_INFINITE
    return ns // 1_000_000_000, ns % 1_000_000_000


def _policy(value: Any) -> str:
    name = getattr(value, "name", str(value)).lower()
    return {"unknown": "unknown"}.get(name, name)


def qos_yaml(profiles: list[Any]) -> str:
    """``offered_qos_profiles`` channel metadata: the publishers' QoS as the YAML list rosbag2
    writes (policy names as strings, durations as sec/nsec)."""
    lines = []
    for q in profiles:
        fields = [("history", _policy(q.history)), ("depth", int(q.depth)),
                  ("reliability", _policy(q.reliability)), ("durability", _policy(q.durability))]
        lines.append(f"- {fields[0][0]}: {fields[0][1]}")
        lines += [f"  {k}: {v}" for k, v in fields[1:]]
        for key in ("deadline", "lifespan"):
            sec, nsec = _duration(getattr(q, key, None))
            lines += [f"  {key}:", f"    sec: {sec}", f"    nsec: {nsec}"]
        lines.append(f"  liveliness: {_policy(q.liveliness)}")
        sec, nsec = _duration(getattr(q, "liveliness_lease_duration", None))
        lines += ["  liveliness_lease_duration:", f"    sec: {sec}", f"    nsec: {nsec}"]
        lines.append(f"  avoid_ros_namespace_conventions: {str(bool(q.avoid_ros_namespace_conventions)).lower()}")
    return "\n".join(lines) + ("\n" if lines else "")
