"""`ros2-pilco echo <topic>`: a small stand-in for `ros2 topic echo` (no ros2 CLI on PyPI).

The message type is discovered from the graph; messages are printed as YAML-like
blocks separated by `---`. The subscription matches the publishers' QoS, as `ros2 topic
echo` does: transient local for policy and model (so the latest message arrives), best
effort for `/clock`.
"""

from __future__ import annotations

import importlib
import sys
import time
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy


def message_class(type_name: str) -> Any:
    """'pkg/msg/Name' -> the Python message class."""
    pkg, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def to_plain(msg: Any) -> Any:
    """A ROS message as nested dicts/lists of plain values."""
    if hasattr(msg, "get_fields_and_field_types"):
        return {f: to_plain(getattr(msg, f)) for f in msg.get_fields_and_field_types()}
    if isinstance(msg, (list, tuple)) or type(msg).__name__ in ("array", "ndarray"):
        return [to_plain(v) for v in msg]
    return msg


def format_plain(value: Any, indent: int = 0) -> str:
    pad = "  " * indent
    if isinstance(value, dict):
        lines = []
        for k, v in value.items():
            if isinstance(v, dict) or (isinstance(v, list) and v and isinstance(v[0], dict)):
                lines.append(f"{pad}{k}:\n{format_plain(v, indent + 1)}")
            else:
                lines.append(f"{pad}{k}: {v!r}" if isinstance(v, str) else f"{pad}{k}: {v}")
        return "\n".join(lines)
    if isinstance(value, list):
        return "\n".join(f"{pad}-\n{format_plain(v, indent + 1)}" for v in value)
    return f"{pad}{value}"


def main(topic: str, *, count: int = 0, namespace: str = "/pilco", timeout: float = 30.0) -> int:
    full = topic if topic.startswith("/") else f"{namespace.rstrip('/')}/{topic}"
    rclpy.init()
    node = Node("pilco_echo")
    received = 0
    try:
        deadline = time.monotonic() + timeout
        types: list[str] = []
        while not types:
            types = dict(node.get_topic_names_and_types()).get(full, [])
            if not types:
                if time.monotonic() > deadline:
                    print(f"no publisher on {full} after {timeout:.0f} s", file=sys.stderr)
                    return 1
                rclpy.spin_once(node, timeout_sec=0.1)
        cls = message_class(types[0])
        infos = node.get_publishers_info_by_topic(full)
        latched = any(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
        reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
        qos = QoSProfile(depth=10,
                         reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)

        def show(msg: Any) -> None:
            nonlocal received
            received += 1
            print(format_plain(to_plain(msg)) + "\n---", flush=True)

        node.create_subscription(cls, full, show, qos)
        while rclpy.ok() and (count <= 0 or received < count):
            rclpy.spin_once(node, timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0
