"""Real-DDS test harness: isolated ROS environments, node processes, graph polling.

Every test gets its own ``ROS_DOMAIN_ID`` with discovery limited to localhost,
its own log/home directories, and node processes started as real child
processes of the venv's interpreter. Waiting is done by polling the ROS graph
(never by fixed sleeps): Fast DDS discovery is usually ~0.2 s, sometimes ~3 s.
No rclpy mocks anywhere.
"""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile

from ros2_pilco.nodes.runtime import DISCOVERY_SETTLE

VENV = Path(sys.prefix)
_domain_counter = itertools.count()


def allocate_domain_id() -> int:
    """A domain id unique to this test (in :func:`domain_range`, away from the default 0).

    pytest-xdist workers (``PYTEST_XDIST_WORKER`` = gw0, gw1, ...) draw from disjoint
    ranges, so tests running side by side never share a domain; the process id spreads
    separate pytest runs over the range.
    """
    low, high = domain_range()
    workers = max(1, int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")))
    worker = int(os.environ.get("PYTEST_XDIST_WORKER", "gw0").lstrip("gw") or 0) % workers
    span = max(1, (high - low + 1) // workers)
    return low + worker * span + (os.getpid() * 7 + next(_domain_counter)) % span


def domain_range() -> tuple[int, int]:
    """The domain ids tests may use: ``ROS2_PILCO_TEST_DOMAINS=low-high`` (default 1-200), so
    test runs side by side on one machine can be given disjoint ranges."""
    text = os.environ.get("ROS2_PILCO_TEST_DOMAINS", "1-200")
    try:
        low, high = (int(v) for v in text.split("-"))
    except ValueError:
        raise ValueError(f"ROS2_PILCO_TEST_DOMAINS={text!r}: expected low-high, e.g. 1-200") from None
    if not 0 <= low <= high <= 232:
        raise ValueError(f"ROS2_PILCO_TEST_DOMAINS={text!r}: ids must satisfy 0 <= low <= high <= 232")
    return low, high


def ros_environment(tmp: Path, domain_id: int) -> dict[str, str]:
    """Environment for child node processes of one test."""
    env = dict(os.environ)
    env.update(
        ROS_DOMAIN_ID=str(domain_id),
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        ROS_LOG_DIR=str(tmp / "ros_log"),
        ROS_HOME=str(tmp / "ros_home"),
        AMENT_PREFIX_PATH=str(VENV) + (":" + env["AMENT_PREFIX_PATH"] if env.get("AMENT_PREFIX_PATH") else ""),
        PYTHONUNBUFFERED="1",
    )
    for d in ("ros_log", "ros_home"):
        (tmp / d).mkdir(parents=True, exist_ok=True)
    return env


def wait_until(predicate: Callable[[], Any], timeout: float, what: str, interval: float = 0.02) -> Any:
    """Poll ``predicate`` until it returns something truthy; fail with ``what`` after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout:.1f} s waiting for {what}")
        time.sleep(interval)


@dataclass
class NodeProcess:
    """One node (or launcher) running as a separate OS process with captured output."""

    name: str
    cmd: list[str]
    env: dict[str, str]
    log_path: Path
    proc: subprocess.Popen | None = None

    def start(self) -> "NodeProcess":
        self._log = open(self.log_path, "ab")
        self.proc = subprocess.Popen(self.cmd, env=self.env, stdout=self._log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True)
        return self

    def output(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, sig: int = signal.SIGINT, timeout: float = 40.0) -> int:
        """Send ``sig`` (default SIGINT, as Ctrl-C) and wait; return the exit code."""
        assert self.proc is not None
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.dump_stacks()
                self.kill()
                raise AssertionError(f"{self.name} did not exit within {timeout} s of signal {sig}:\n"
                                     f"{self.output()[-8000:]}")
        self._log.close()
        return self.proc.returncode

    def dump_stacks(self, wait: float = 2.0) -> None:
        """Have a hung node print every thread's stack into its log (runtime.run_node, SIGUSR1)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGUSR1)
            time.sleep(wait)

    def kill(self) -> None:
        """SIGKILL the process (a crash, as `kill -9`)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)


@dataclass
class RosSandbox:
    """Per-test ROS world: env for children, process management and an in-test probe node."""

    tmp: Path
    domain_id: int
    env: dict[str, str]
    processes: list[NodeProcess] = field(default_factory=list)
    _context: Context | None = None
    _node: Node | None = None
    _executor: SingleThreadedExecutor | None = None
    _thread: threading.Thread | None = None

    # ---- child processes -------------------------------------------------------------
    def start(self, name: str, *args: str, python_module: str | None = None,
              extra_env: dict | None = None) -> NodeProcess:
        """Start ``python -m <module> args`` or a console script ``args[0]`` from the venv."""
        if python_module is not None:
            cmd = [sys.executable, "-m", python_module, *args]
        else:
            exe = VENV / "bin" / args[0]
            cmd = [str(exe), *args[1:]]
        env = dict(self.env, **(extra_env or {}))
        p = NodeProcess(name, cmd, env, self.tmp / f"{name}.log").start()
        self.processes.append(p)
        return p

    def stop_all(self) -> dict[str, int]:
        codes = {}
        for p in reversed(self.processes):
            if p.proc is not None and p.proc.returncode is None:
                try:
                    codes[p.name] = p.stop()
                except AssertionError:
                    codes[p.name] = -9
        return codes

    # ---- probe node in the test process ------------------------------------------------
    @property
    def node(self) -> Node:
        if self._node is None:
            self._context = Context()
            rclpy.init(context=self._context, domain_id=self.domain_id)
            self._node = rclpy.create_node("test_probe", context=self._context)
            self._executor = SingleThreadedExecutor(context=self._context)
            self._executor.add_node(self._node)
            self._thread = threading.Thread(target=self._spin, daemon=True)
            self._thread.start()
        return self._node

    def _spin(self) -> None:
        assert self._executor is not None and self._context is not None
        while self._context.ok():
            try:
                self._executor.spin_once(timeout_sec=0.05)
            except Exception:  # context shut down under us
                if not self._context.ok():
                    return
                raise

    def close(self) -> None:
        if self._node is not None:
            assert self._context is not None
            self._node.destroy_node()
            rclpy.shutdown(context=self._context)
            if self._thread is not None:
                self._thread.join(timeout=5)
            self._node = None

    # ---- graph polling ------------------------------------------------------------------
    def wait_for_node(self, name: str, timeout: float = 20.0) -> None:
        wait_until(lambda: name in self.node.get_node_names(), timeout, f"node {name!r}")

    def wait_for_topic(self, topic: str, timeout: float = 20.0, publishers: int = 1) -> None:
        wait_until(lambda: self.node.count_publishers(topic) >= publishers, timeout, f"publisher on {topic}")

    def wait_for_service(self, service: str, timeout: float = 20.0) -> None:
        names = lambda: [n for n, _ in self.node.get_service_names_and_types()]  # noqa: E731
        wait_until(lambda: service in names(), timeout, f"service {service}")

    def subscribe(self, msg_type: Any, topic: str, qos: QoSProfile | int = 50) -> "Collector":
        col = Collector()
        sub = self.node.create_subscription(msg_type, topic, col.add, qos)
        col.subscription = sub
        return col

    def unsubscribe(self, col: "Collector") -> None:
        """Stop receiving on ``col``'s topic (its messages so far stay); Python deserialising a
        50 Hz stream costs the test process a good part of a core."""
        if col.subscription is not None:
            self.node.destroy_subscription(col.subscription)
            col.subscription = None

    def call(self, srv_type: Any, service: str, request: Any, timeout: float = 20.0) -> Any:
        client = self.node.create_client(srv_type, service)
        wait_until(client.service_is_ready, timeout, f"service {service} ready")
        # The new client sees the server at once (its endpoints are known to this process); the
        # server may not have matched the client's response reader yet, and Fast DDS drops a
        # response that finds it unmatched (runtime.DISCOVERY_SETTLE). Under the suite's load
        # the server's discovery lags more than in a user's shell: wait longer than the nodes do.
        time.sleep(2 * DISCOVERY_SETTLE)
        future = client.call_async(request)
        wait_until(future.done, timeout, f"response from {service}")
        self.node.destroy_client(client)
        return future.result()


class Collector:
    """Thread-safe message collector for a subscription."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.messages: list[Any] = []
        self.stamps: list[float] = []
        self.subscription = None

    def add(self, msg: Any) -> None:
        with self._lock:
            self.messages.append(msg)
            self.stamps.append(time.monotonic())

    def __len__(self) -> int:
        with self._lock:
            return len(self.messages)

    def last(self) -> Any:
        with self._lock:
            return self.messages[-1] if self.messages else None

    def snapshot(self) -> list[Any]:
        with self._lock:
            return list(self.messages)

    def wait_for(self, count: int = 1, timeout: float = 20.0, where: Callable[[Any], bool] | None = None) -> list[Any]:
        def enough():
            msgs = self.snapshot()
            if where is not None:
                msgs = [m for m in msgs if where(m)]
            return msgs if len(msgs) >= count else None

        return wait_until(enough, timeout, f"{count} message(s)")
