"""Start a node process so that Ctrl-C at any moment ends it cleanly.

Importing a node module (rclpy, numpy, scipy; JAX for the learner) takes seconds, more on a
loaded machine. A SIGINT in that time (a launcher stopping a half-started system) would end
the process with a KeyboardInterrupt traceback and exit code -2. Here the interrupt ends it
with code 0 instead; once the module is imported, ``runtime.run_node`` takes over.

``python -m ros2_pilco.nodes.start <node> [--ros-args ...]`` (the launcher), the
``ros2-pilco-<node>`` console scripts and the ``ros2 run`` executables all come here.
"""

from __future__ import annotations

import importlib
import signal
import sys
from typing import Sequence

NODES = ("plant", "controller", "monitor", "learner")


def _interrupted(signum: int, frame: object) -> None:
    raise SystemExit(0)


def start(node: str, argv: Sequence[str] | None = None) -> int:
    """Import ``ros2_pilco.nodes.<node>`` with Ctrl-C meaning "exit cleanly", then run it."""
    if node not in NODES:
        print(f"unknown node {node!r}; choose from {', '.join(NODES)}", file=sys.stderr)
        return 2
    previous = signal.signal(signal.SIGINT, _interrupted)
    try:
        module = importlib.import_module(f"ros2_pilco.nodes.{node}")
    finally:
        signal.signal(signal.SIGINT, previous)
    return int(module.main(list(sys.argv if argv is None else argv)))


def plant() -> int:
    return start("plant")


def controller() -> int:
    return start("controller")


def monitor() -> int:
    return start("monitor")


def learner() -> int:
    return start("learner")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        print(f"usage: python -m ros2_pilco.nodes.start {{{','.join(NODES)}}} [--ros-args ...]", file=sys.stderr)
        sys.exit(2)
    sys.exit(start(sys.argv[1], [sys.argv[0], *sys.argv[2:]]))
