"""A small multi-process launcher for the ros2_pilco nodes (no `launch`/`launch_ros` needed).

Starts each node as a separate process of this interpreter, prefixes every
output line with the node name, forwards SIGINT/SIGTERM to all nodes, respawns
a node that died when asked to, and otherwise exits non-zero as soon as a node
dies unexpectedly. On a real ROS 2 install, `launch/ros2_pilco.launch.py` does
the same job with the same parameters file.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Sequence

log = logging.getLogger("ros2_pilco.launch")

NODE_MODULES = {
    "plant": "ros2_pilco.nodes.plant",
    "controller": "ros2_pilco.nodes.controller",
    "monitor": "ros2_pilco.nodes.monitor",
    "learner": "ros2_pilco.nodes.learner",
    "bridge": "ros2_pilco.nodes.bridge",  # in place of the plant: a robot (--nodes bridge controller monitor learner)
}
DEFAULT_PARAMS = Path(__file__).resolve().parent / "config" / "pilco.yaml"
# Thread-pool variables of the BLAS/LAPACK builds numpy and scipy ship with. Four node
# processes on a few cores each spawning one BLAS thread per core oversubscribe the CPU:
# measured under load, a 300 x 300 Cholesky + solve took 24 ms with OpenBLAS's default
# threads and 8 ms with one thread (n = 1000: 172 vs 163 ms).
BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


@dataclass
class NodeSpec:
    """How to start one node process."""

    name: str
    argv: list[str]
    env: dict[str, str] = field(default_factory=dict)  # added to (and overriding) os.environ


@dataclass
class _Running:
    spec: NodeSpec
    proc: subprocess.Popen
    respawns: int = 0
    threads: list[threading.Thread] = field(default_factory=list)


def node_specs(nodes: Sequence[str], *, namespace: str, params_file: Path | None,
               overrides: dict[str, dict[str, str]] | None = None, blas_threads: int = 1) -> list[NodeSpec]:
    """Build the command lines: `python -m <module> --ros-args -r __ns:=<ns> --params-file <f> -p k:=v`.

    ``blas_threads`` > 0 caps each node's BLAS thread pool unless the caller's environment
    already sets that variable; 0 leaves the environment alone.
    """
    if blas_threads < 0:
        raise ValueError(f"blas_threads must be >= 0, got {blas_threads}")
    env = {v: str(blas_threads) for v in BLAS_THREAD_VARS if blas_threads and v not in os.environ}
    specs = []
    for name in nodes:
        if name not in NODE_MODULES:
            raise ValueError(f"unknown node {name!r}; choose from {', '.join(NODE_MODULES)}")
        # via nodes.start: Ctrl-C while the node is still importing exits cleanly too
        argv = [sys.executable, "-m", "ros2_pilco.nodes.start", name, "--ros-args", "-r", f"__ns:={namespace}"]
        if params_file is not None:
            argv += ["--params-file", str(params_file)]
        for key, value in (overrides or {}).get(name, {}).items():
            argv += ["-p", f"{key}:={value}"]
        specs.append(NodeSpec(name, argv, dict(env)))
    return specs


def _pump(name: str, stream: IO[bytes], out: IO[str], lock: threading.Lock) -> None:
    for raw in iter(stream.readline, b""):
        line = raw.decode(errors="replace").rstrip("\n")
        with lock:
            out.write(f"[{name}] {line}\n")
            out.flush()
    stream.close()


class Launcher:
    """Supervise a set of node processes until a signal arrives or a node dies."""

    def __init__(self, specs: Sequence[NodeSpec], *, respawn: bool = False, respawn_delay: float = 1.0,
                 max_respawns: int = 20, out: IO[str] | None = None, stop_timeout: float = 15.0) -> None:
        self.specs = list(specs)
        self.respawn = respawn
        self.respawn_delay = respawn_delay
        self.max_respawns = max_respawns
        self.out = out or sys.stdout
        self.stop_timeout = stop_timeout
        self._lock = threading.Lock()
        self._running: dict[str, _Running] = {}
        self._stop = threading.Event()

    def _say(self, text: str) -> None:
        with self._lock:
            self.out.write(f"[launch] {text}\n")
            self.out.flush()

    def _spawn(self, spec: NodeSpec, respawns: int = 0) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1", **spec.env)
        proc = subprocess.Popen(spec.argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, env=env, start_new_session=True)
        run = _Running(spec, proc, respawns)
        t = threading.Thread(target=_pump, args=(spec.name, proc.stdout, self.out, self._lock), daemon=True)
        t.start()
        run.threads.append(t)
        self._running[spec.name] = run
        self._say(f"started {spec.name} (pid {proc.pid})")

    def _on_signal(self, signum: int, _frame: object) -> None:
        self._say(f"received {signal.Signals(signum).name}, stopping nodes")
        self._stop.set()

    def run(self) -> int:
        """Start all nodes and supervise them; return the launcher's exit code."""
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            for spec in self.specs:
                self._spawn(spec)
            code = self._supervise()
        finally:
            self._shutdown()
            for s, h in old.items():
                signal.signal(s, h)
        return code

    def _supervise(self) -> int:
        while not self._stop.wait(0.1):
            for name, run in list(self._running.items()):
                rc = run.proc.poll()
                if rc is None:
                    continue
                self._say(f"{name} exited unexpectedly with code {rc}")
                if self.respawn and run.respawns < self.max_respawns:
                    time.sleep(self.respawn_delay)
                    self._spawn(run.spec, run.respawns + 1)
                    self._say(f"respawned {name} ({run.respawns + 1}/{self.max_respawns})")
                else:
                    return 1
        return 0

    def _shutdown(self) -> None:
        for run in self._running.values():
            if run.proc.poll() is None:
                run.proc.send_signal(signal.SIGINT)
        deadline = time.monotonic() + self.stop_timeout
        for name, run in self._running.items():
            try:
                run.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self._say(f"{name} ignored SIGINT for {self.stop_timeout:.0f} s, killing it")
                run.proc.kill()
                run.proc.wait()
            for t in run.threads:
                t.join(timeout=2)
            self._say(f"{name} stopped (code {run.proc.returncode})")
