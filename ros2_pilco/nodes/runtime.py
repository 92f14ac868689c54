"""Shared node entry-point plumbing: init, spin, clean shutdown on SIGINT/SIGTERM."""

from __future__ import annotations

from typing import Callable, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node


def run_node(factory: Callable[[], Node], args: Sequence[str] | None = None, *, threads: int = 1) -> int:
    """Create the node, spin until Ctrl-C / SIGTERM, shut down cleanly, return the exit code.

    rclpy's default signal handlers turn SIGINT and SIGTERM into a context
    shutdown, which ends ``spin``; either way the node is destroyed and 0 is
    returned so a supervisor sees a clean exit.
    """
    node = None
    try:
        rclpy.init(args=args)
        node = factory()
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
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0
