"""Shared node entry-point plumbing: init, spin, clean shutdown on SIGINT/SIGTERM."""

from __future__ import annotations

import faulthandler
import os
import signal
import sys
import threading
from typing import Callable, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node

# Seconds the process may take to end once the node is closed (entities destroyed, the
# context shut down, executor threads joined by the interpreter) before it leaves anyway.
EXIT_GRACE = 10.0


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
    ``EXIT_GRACE`` s after the node closed ends the process anyway, so Ctrl-C always works.
    """
    if hasattr(signal, "SIGUSR1"):
        faulthandler.register(signal.SIGUSR1, all_threads=True)
    node = None
    name = "node"
    try:
        rclpy.init(args=args)
        node = factory()
        name = node.get_name()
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
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0
