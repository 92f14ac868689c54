"""Start a node process so that Ctrl-C at any moment ends it cleanly.

Importing a node module (rclpy, numpy, scipy; JAX for the learner) takes seconds, more on a
loaded machine. A SIGINT in that time (a launcher stopping a half-started system) would end
the process with a KeyboardInterrupt traceback and exit code -2. Here the interrupt ends it
with code 0 instead, until ``runtime.run_node`` installs the node's own handlers.

The interrupt must not be raised as an exception: one that arrives while a C extension
initialises (rclpy's ``_rclpy_pybind11``) is turned by pybind11 into ``ImportError:
initialization failed``. Nothing is open yet that needs closing (the node
does not exist), so the handler ends the process at once.

``python -m ros2_pilco.nodes.start <node> [--ros-args ...]`` (the launcher), the
``ros2-pilco-<node>`` console scripts and the ``ros2 run`` executables all come here.
"""

from __future__ import annotations

import os
import signal

# first of all: an interrupt from here on ends the process with code 0 (see above)
signal.signal(signal.SIGINT, lambda signum, frame: os._exit(0))

import importlib  # noqa: E402
import sys  # noqa: E402
from types import ModuleType  # noqa: E402
from typing import Sequence  # noqa: E402

NODES = ("plant", "controller", "monitor", "learner", "bridge")


def _interrupted(signum: int, frame: object) -> None:
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(0)


def import_interruptibly(module: str) -> ModuleType:
    """Import ``module`` with SIGINT meaning "exit 0 now"; the handler stays installed after
    the import, so an interrupt before the node installs its own still exits cleanly."""
    signal.signal(signal.SIGINT, _interrupted)
    return importlib.import_module(module)


def start(node: str, argv: Sequence[str] | None = None) -> int:
    """Import ``ros2_pilco.nodes.<node>`` with Ctrl-C meaning "exit cleanly", then run it."""
    if node not in NODES:
        print(f"unknown node {node!r}; choose from {', '.join(NODES)}", file=sys.stderr)
        return 2
    module = import_interruptibly(f"ros2_pilco.nodes.{node}")
    return int(module.main(list(sys.argv if argv is None else argv)))


def plant() -> int:
    return start("plant")


def controller() -> int:
    return start("controller")


def monitor() -> int:
    return start("monitor")


def learner() -> int:
    return start("learner")


def bridge() -> int:
    return start("bridge")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        print(f"usage: python -m ros2_pilco.nodes.start {{{','.join(NODES)}}} [--ros-args ...]", file=sys.stderr)
        sys.exit(2)
    sys.exit(start(sys.argv[1], [sys.argv[0], *sys.argv[2:]]))
