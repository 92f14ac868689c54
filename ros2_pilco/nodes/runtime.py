"""Shared node plumbing: init, spin, clean shutdown on SIGINT/SIGTERM; steady timers and stamps."""

from __future__ import annotations

import faulthandler
import logging
import os
import signal
import sys
import threading
import time
from typing import Callable, Sequence

import rclpy
import rclpy.logging
from builtin_interfaces.msg import Time
from rclpy.callback_groups import CallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.timer import Timer

from ros2_pilco.nodes.params import ParameterError

# Seconds the process may take to end once the node is closed (entities destroyed, the
# context shut down, executor threads joined by the interpreter) before it leaves anyway.
EXIT_GRACE = 10.0
SPIN_SLICE = 0.1  # s: longest wait of the executor before the stop flag is checked again
DRAIN_GRACE = 2.0  # s: the executor still runs after close while the node says it is draining
ACK_GRACE = 1.0  # s, in all: at exit, reliable publishers wait for their subscribers' acknowledgements
# A client that has just seen its server waits this long before its first request. Seeing the
# server means this side has matched the server's endpoints; the server matching the client's
# response reader can lag behind under load, and Fast DDS drops a response whose reader is
# still unmatched 100 ms after the request ("client will not receive response"): the request
# is carried out and its answer lost.
DISCOVERY_SETTLE = 0.5


def spin_for(node: Node, seconds: float) -> None:
    """Spin ``node`` in this thread for ``seconds`` (a one-shot command-line client)."""
    deadline = time.monotonic() + seconds
    while rclpy.ok() and (left := deadline - time.monotonic()) > 0:
        rclpy.spin_once(node, timeout_sec=min(left, SPIN_SLICE))


def steady_timer(node: Node, period: float, callback: Callable[[], None],
                 callback_group: CallbackGroup | None = None) -> Timer:
    """A timer on the steady clock: it fires every ``period`` wall seconds whatever the node's
    own clock does. With ``use_sim_time`` the node's clock follows ``/clock``, which stands
    still while a lockstep plant waits and is driven by the plant itself; periodic status,
    diagnostics and the plant's stepping keep going on this one, and the messages they
    publish are still stamped with the node's (simulated) time."""
    return node.create_timer(period, callback, callback_group=callback_group,
                             clock=Clock(clock_type=ClockType.STEADY_TIME))


def stamp_now(node: Node) -> Time | None:
    """The node's time as a message stamp; None while it runs on simulated time and no
    ``/clock`` has arrived yet (its clock reads 0, "no time"): status and diagnostics then wait
    for the simulated plant's first tick rather than go out stamped 0."""
    clock = node.get_clock()
    now = clock.now()
    if now.nanoseconds == 0 and getattr(clock, "ros_time_is_active", False):
        node.get_logger().info("use_sim_time is on: waiting for /clock before publishing status",
                               once=True)
        return None
    return now.to_msg()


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


def _force_exit(name: str, why: str) -> None:
    """Leave a shutdown that hangs: stack dump on stderr (for a bug report), then exit 0.

    The timer runs it only after the node's ``close()``, so whatever the node must keep is
    on disk; a second Ctrl-C runs it at once, as the user asked.
    """
    sys.stderr.write(f"[WARN] [{name}]: {why}; exiting now. Threads:\n")
    faulthandler.dump_traceback(all_threads=True)
    sys.stderr.flush()
    os._exit(0)


def _flush_reliable(node: Node, seconds: float) -> None:
    """Wait, at most ``seconds`` in all, until every reliable publisher's messages are
    acknowledged: a sample published just before Ctrl-C and lost on its first send is resent
    before the node's DDS writer goes, so a recorder or learner still gets it."""
    from rclpy.duration import Duration

    until = time.monotonic() + seconds
    for pub in list(node.publishers):
        left = until - time.monotonic()
        if left <= 0:
            return
        try:
            pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))
        except Exception:  # the context may be gone already (an external shutdown)
            return


def run_node(factory: Callable[[], Node], args: Sequence[str] | None = None, *, threads: int = 1) -> int:
    """Create the node, spin until Ctrl-C / SIGTERM, shut down cleanly, return the exit code.

    SIGINT and SIGTERM are handled here, not by rclpy's handlers: a node blocked in rclpy.spin
    can stay in its wait (``_wait_for_ready_callbacks``) after SIGINT until it is killed. The
    executor spins in slices of
    ``SPIN_SLICE`` s, so the Python handler runs within one slice and ends the loop; the
    node is closed and destroyed and 0 returned, so a supervisor sees a clean exit. A second
    signal exits at once (with a stack dump). ``kill -USR1 <pid>`` prints every thread's
    stack (to see where a node is busy), and a shutdown that has not ended ``EXIT_GRACE`` s
    after the node closed ends the process anyway (code 0; 1 if it hangs in the
    interpreter's final teardown), so Ctrl-C always ends the node.
    """
    if hasattr(signal, "SIGUSR1"):
        faulthandler.register(signal.SIGUSR1, all_threads=True)
    node = None
    executor = None
    name = "node"
    stop = threading.Event()

    def on_signal(signum: int, frame: object) -> None:
        if stop.is_set():
            _force_exit(name, f"second signal {signum}")
        stop.set()

    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, on_signal)
        core_log = forward_core_logging()
        try:
            node = factory()
        except ParameterError as exc:  # a user's start-up value: one clear line, no traceback
            rclpy.logging.get_logger("ros2_pilco").error(str(exc))
            return 2
        name = node.get_name()
        core_log.logger = node.get_logger()
        executor = MultiThreadedExecutor(num_threads=threads) if threads > 1 else SingleThreadedExecutor()
        executor.add_node(node)
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=SPIN_SLICE)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        # An external shutdown of the context while a multi-threaded executor builds its
        # next wait set raises RCLError instead of ExternalShutdownException.
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if callable(close):
                close()
            # work the node ends after close in its own callbacks (the bridge answers a reset in
            # progress as failed) gets the executor for up to DRAIN_GRACE s
            draining = getattr(node, "draining", None)
            until = time.monotonic() + DRAIN_GRACE
            while executor is not None and callable(draining) and draining() and time.monotonic() < until:
                try:
                    executor.spin_once(timeout_sec=SPIN_SLICE)
                except Exception:  # the context may be gone already (an external shutdown)
                    break
            _flush_reliable(node, ACK_GRACE)
        watchdog = threading.Timer(EXIT_GRACE, _force_exit, args=(name, f"shutdown still not finished "
                                                                          f"{EXIT_GRACE:g} s after the node closed"))
        watchdog.daemon = True
        watchdog.start()
        # Past the interpreter's thread joins (DDS participant teardown at finalisation), no
        # Python thread runs any more; faulthandler's C watchdog still does (exit code 1).
        faulthandler.dump_traceback_later(EXIT_GRACE + 5.0, exit=True)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
