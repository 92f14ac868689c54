"""Shared node entry-point plumbing: init, spin, clean shutdown on SIGINT/SIGTERM."""

from __future__ import annotations

import faulthandler
import logging
import os
import signal
import sys
import threading
from typing import Callable, Sequence

import rclpy
import rclpy.logging
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node

# Seconds the process may take to end once the node is closed (entities destroyed, the
# context shut down, executor threads joined by the interpreter) before it leaves anyway.
EXIT_GRACE = 10.0


class NodeLogHandler(logging.Handler):
    """Forward the core's Python ``logging`` records (``ros2_pilco.*``) to ROS logging, so a
    policy-search restart or a torn journal line shows up in the node's log (and /rosout once
    ``logger`` is the node's)."""

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.logger = rclpy.logging.get_logger("ros2_pilco")

    def emit(self, record: logging.LogRecord) -> None:
        try:
            text = f"[{record.name}] {record.getMessage()}"
            if record.levelno >= logging.ERROR:
                self.logger.error(text)
            elif record.levelno >= logging.WARNING:
                self.logger.warning(text)
            else:
                self.logger.info(text)
        except Exception:  # noqa: BLE001 - logging must never take the node down
            self.handleError(record)


def forward_core_logging() -> NodeLogHandler:
    """Route INFO and above from ``ros2_pilco.*`` loggers to ROS logging (only there)."""
    root = logging.getLogger("ros2_pilco")
    for h in [h for h in root.handlers if isinstance(h, NodeLogHandler)]:
        root.removeHandler(h)
    handler = NodeLogHandler()
    root.addHandler(handler)
    root.setLevel(logging.INFO)
    root.propagate = False
    return handler


def _force_exit(name: str) -> None:
    """Leave a shutdown that hangs: stack dump on stderr (for a bug report), then exit 0.

    Runs only after the node's ``close()``, so whatever the node must keep is on disk.
    """
    sys.stderr.write(f"[WARN] [{name}]: shutdown still not finished {EXIT_GRACE:g} s after the node closed; "
                     "exiting now. Threads:\n")
    faulthandler.dump_traceback(all_threads=True)
    sys.stderr.flush()
    os._exit(0)


def run_node(factory: Callable[[], Node], args: Sequence[str] | None = None, *, threads: int = 1) -> int:
    """Create the node, spin until Ctrl-C / SIGTERM, shut down cleanly, return the exit code.

    rclpy's default signal handlers turn SIGINT and SIGTERM into a context
    shutdown, which ends ``spin``; either way the node is destroyed and 0 is
    returned so a supervisor sees a clean exit. ``kill -USR1 <pid>`` prints every
    thread's stack (to see where a node is busy), and a shutdown that has not ended
    ``EXIT_GRACE`` s after the node closed ends the process anyway (code 0; 1 if it hangs in
    the interpreter's final teardown), so Ctrl-C always ends the node.
    """
    if hasattr(signal, "SIGUSR1"):
        faulthandler.register(signal.SIGUSR1, all_threads=True)
    node = None
    name = "node"
    try:
        rclpy.init(args=args)
        core_log = forward_core_logging()
        node = factory()
        name = node.get_name()
        core_log.logger = node.get_logger()
        if threads > 1:
            executor = MultiThreadedExecutor(num_threads=threads)
            executor.add_node(node)
            executor.spin()
        else:
            rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        # A signal can shut the context down while a multi-threaded executor is building
        # its next wait set; rclpy then raises RCLError instead of ExternalShutdownException.
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if callable(close):
                close()
        watchdog = threading.Timer(EXIT_GRACE, _force_exit, args=(name,))
        watchdog.daemon = True
        watchdog.start()
        # Past the interpreter's thread joins (DDS participant teardown at finalisation), no
        # Python thread runs any more; faulthandler's C watchdog still does (exit code 1).
        faulthandler.dump_traceback_later(EXIT_GRACE + 5.0, exit=True)
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0
