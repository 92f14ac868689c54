"""Both launchers of the ros2_pilco graph: the description they share, and a small multi-process
launcher (no `launch`/`launch_ros` needed).

:func:`describe` is the one description of the graph: which nodes, in which namespace, with
which parameters (the parameters file, then ``scenario``, ``use_sim_time`` and the caller's
overrides), environment and SROS2 enclave. ``ros2-pilco launch`` turns it into command lines
(:func:`node_specs`) and runs them with :class:`Launcher`; ``launch/ros2_pilco.launch.py``
turns it into ``launch_ros`` Node actions (:func:`launch_file_nodes`, from the launch
arguments in :data:`LAUNCH_ARGUMENTS`), so the two start the same graph.

:class:`Launcher` starts each node as a separate process of this interpreter, prefixes every
output line with the node name, forwards SIGINT/SIGTERM to all nodes, respawns a node that
died when asked to, and otherwise exits non-zero as soon as a node dies unexpectedly.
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
from typing import IO, Any, Mapping, Sequence

log = logging.getLogger("ros2_pilco.launch")

NODE_MODULES = {
    "plant": "ros2_pilco.nodes.plant",
    "controller": "ros2_pilco.nodes.controller",
    "monitor": "ros2_pilco.nodes.monitor",
    "learner": "ros2_pilco.nodes.learner",
    "bridge": "ros2_pilco.nodes.bridge",  # in place of the plant: a robot (--nodes bridge controller monitor learner)
}
DEFAULT_NODES = ("plant", "controller", "monitor", "learner")
DEFAULT_NAMESPACE = "/pilco"
DEFAULT_SCENARIO = "cartpole"
DEFAULT_PARAMS = Path(__file__).resolve().parent / "config" / "pilco.yaml"
RESPAWN_DELAY = 1.0  # s before a dead node is started again
# Thread-pool variables of the BLAS/LAPACK builds numpy and scipy ship with. Four node
# processes on a few cores each spawning one BLAS thread per core oversubscribe the CPU:
# measured under load, a 300 x 300 Cholesky + solve took 24 ms with OpenBLAS's default
# threads and 8 ms with one thread (n = 1000: 172 vs 163 ms).
BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
SIM_TIME_CHOICES = ("auto", "true", "false")


@dataclass(frozen=True)
class NodeLaunch:
    """One node of the graph as both launchers start it."""

    name: str  # node name = `ros2 run ros2_pilco <name>` executable = module ros2_pilco.nodes.<name>
    namespace: str
    parameters: dict[str, Any]  # applied after the parameters file, so they beat it
    env: dict[str, str]  # added to (and overriding) the launcher's environment
    enclave: str  # SROS2 enclave (security/ros2_pilco_policy.xml); used when ROS_SECURITY_ENABLE=true


def sim_time_for(nodes: Sequence[str], choice: str | bool | None = "auto") -> bool:
    """``use_sim_time`` of the graph: on when the simulated plant runs ("auto"), or as chosen.

    The simulated plant publishes ``/clock``; a real robot's graph (no plant node) runs on wall time.
    """
    if isinstance(choice, bool):
        return choice
    if choice in (None, "auto"):
        return "plant" in nodes
    if choice not in SIM_TIME_CHOICES:
        raise ValueError(f"use_sim_time must be one of {', '.join(SIM_TIME_CHOICES)}, got {choice!r}")
    return choice == "true"


def describe(nodes: Sequence[str] = DEFAULT_NODES, *, namespace: str = DEFAULT_NAMESPACE,
             scenario: str = DEFAULT_SCENARIO, sim_time: str | bool | None = "auto",
             overrides: Mapping[str, Mapping[str, Any]] | None = None, blas_threads: int = 1) -> list[NodeLaunch]:
    """The graph: every node gets ``scenario`` and ``use_sim_time``, then its ``overrides``.

    ``blas_threads`` > 0 caps each node's BLAS thread pool unless the caller's environment
    already sets that variable; 0 leaves the environment alone.
    """
    if blas_threads < 0:
        raise ValueError(f"blas_threads must be >= 0, got {blas_threads}")
    unknown = [n for n in nodes if n not in NODE_MODULES]
    if unknown:
        raise ValueError(f"unknown node {unknown[0]!r}; choose from {', '.join(NODE_MODULES)}")
    if not namespace.startswith("/"):
        namespace = "/" + namespace
    use_sim_time = sim_time_for(nodes, sim_time)
    env = {v: str(blas_threads) for v in BLAS_THREAD_VARS if blas_threads and v not in os.environ}
    return [NodeLaunch(name, namespace,
                       {"scenario": scenario, "use_sim_time": use_sim_time, **(overrides or {}).get(name, {})},
                       dict(env), f"{namespace.rstrip('/')}/{name}")
            for name in nodes]


# ------------------------------------------------------------------ `ros2-pilco launch`
@dataclass
class NodeSpec:
    """How to start one node process."""

    name: str
    argv: list[str]
    env: dict[str, str] = field(default_factory=dict)  # added to (and overriding) os.environ
    stop_last: bool = False  # stopped after the others have exited (a recorder sees their last messages)


@dataclass
class _Running:
    spec: NodeSpec
    proc: subprocess.Popen
    respawns: int = 0
    threads: list[threading.Thread] = field(default_factory=list)


def ros_arg_value(value: Any) -> str:
    """A parameter value as ``-p name:=value`` text (rcl parses it as YAML)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def specs_for(graph: Sequence[NodeLaunch], params_file: Path | None) -> list[NodeSpec]:
    """Command lines ``python -m ros2_pilco.nodes.start <node> --ros-args -r __ns:=<ns>
    --enclave <e> --params-file <f> -p k:=v ...`` of a described graph."""
    specs = []
    for d in graph:
        # via nodes.start: Ctrl-C while the node is still importing exits cleanly too
        argv = [sys.executable, "-m", "ros2_pilco.nodes.start", d.name, "--ros-args", "-r", f"__ns:={d.namespace}",
                "--enclave", d.enclave]
        if params_file is not None:
            argv += ["--params-file", str(params_file)]
        for key, value in d.parameters.items():
            argv += ["-p", f"{key}:={ros_arg_value(value)}"]
        specs.append(NodeSpec(d.name, argv, dict(d.env)))
    return specs


def node_specs(nodes: Sequence[str], *, namespace: str, params_file: Path | None,
               overrides: dict[str, dict[str, str]] | None = None, blas_threads: int = 1,
               sim_time: str | bool | None = "auto", scenario: str = DEFAULT_SCENARIO) -> list[NodeSpec]:
    """The command lines of :func:`describe`'s graph (see :func:`specs_for`)."""
    graph = describe(nodes, namespace=namespace, scenario=scenario, sim_time=sim_time, overrides=overrides,
                     blas_threads=blas_threads)
    return specs_for(graph, params_file)


def discovery_defaults(environ: Mapping[str, str]) -> dict[str, str]:
    """``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless the environment already chooses the
    discovery range (``ROS_AUTOMATIC_DISCOVERY_RANGE``, or the older ``ROS_LOCALHOST_ONLY``):
    a learning demo should not appear on every host of the network."""
    if environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") or environ.get("ROS_LOCALHOST_ONLY"):
        return {}
    return {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}


def network_summary(environ: Mapping[str, str], defaulted: Mapping[str, str] | None = None) -> str:
    """One line naming the DDS domain and the discovery range the graph runs with."""
    domain = environ.get("ROS_DOMAIN_ID") or ""
    where = f"ROS_DOMAIN_ID={domain}" if domain else "ROS_DOMAIN_ID=0 (unset)"
    if environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE"):
        rng = environ["ROS_AUTOMATIC_DISCOVERY_RANGE"]
        how = "this launcher's default; export ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET to reach other hosts" \
            if "ROS_AUTOMATIC_DISCOVERY_RANGE" in (defaulted or {}) else "from the environment"
        disc = f"discovery {rng} ({how})"
    elif environ.get("ROS_LOCALHOST_ONLY"):
        disc = f"ROS_LOCALHOST_ONLY={environ['ROS_LOCALHOST_ONLY']} (from the environment)"
    else:
        disc = "discovery SUBNET (the ROS 2 default)"
    peers = f", static peers {environ['ROS_STATIC_PEERS']}" if environ.get("ROS_STATIC_PEERS") else ""
    return f"DDS domain {where}, {disc}{peers}"


# ------------------------------------------------------------------ launch/ros2_pilco.launch.py
#: The launch file's arguments: (name, default, description). Every default is the
#: corresponding default of `ros2-pilco launch`; params_file "" means the packaged file.
LAUNCH_ARGUMENTS: tuple[tuple[str, str, str], ...] = (
    ("namespace", DEFAULT_NAMESPACE, "namespace of all nodes"),
    ("params_file", "", "ROS 2 parameters YAML (default: the packaged config/pilco.yaml)"),
    ("scenario", DEFAULT_SCENARIO, "scenario name or YAML path, given to every node"),
    ("nodes", " ".join(DEFAULT_NODES), "which nodes to start (space-separated)"),
    ("plant_node", "plant", "the node in the plant's place: plant (the simulation) or bridge (a robot)"),
    ("use_sim_time", "auto", "auto: simulated time (/clock) when the simulated plant is started; true | false"),
    ("respawn", "false", "restart a node that dies"),
    ("blas_threads", "1", "BLAS/OpenMP threads per node unless the environment sets them (0: leave it alone)"),
    ("record", "", "also record the graph's topics to this MCAP file (empty: no recording)"),
    ("dashboard", "", "also serve the live dashboard on this localhost port (empty: no dashboard)"),
)


def _flag(name: str, text: str) -> bool:
    if text.strip().lower() in ("true", "1", "yes", "on"):
        return True
    if text.strip().lower() in ("false", "0", "no", "off"):
        return False
    raise ValueError(f"launch argument {name}:={text!r}: expected true or false")


TOOL_MODULES = {"recorder": "ros2_pilco.telemetry.recorder", "dashboard": "ros2_pilco.telemetry.dashboard"}


@dataclass(frozen=True)
class ToolLaunch:
    """A telemetry process started with the graph (``ros2-pilco record`` / ``dashboard``)."""

    name: str  # executable (``ros2 run ros2_pilco <name>``), module TOOL_MODULES[name]
    arguments: tuple[str, ...]
    stop_last: bool  # started before the nodes and stopped after them (the recorder sees everything)


def describe_tools(record: str | None, dashboard: int | None, *, namespace: str = DEFAULT_NAMESPACE,
                   scenario: str = DEFAULT_SCENARIO) -> list[ToolLaunch]:
    """The recorder (into ``record``) and the dashboard (on port ``dashboard``) for the graph."""
    if not namespace.startswith("/"):
        namespace = "/" + namespace
    common = ("--namespace", namespace, "--scenario", str(scenario))
    tools = []
    if record:
        tools.append(ToolLaunch("recorder", ("-o", str(record), *common), stop_last=True))
    if dashboard is not None:
        tools.append(ToolLaunch("dashboard", ("--port", str(int(dashboard)), *common), stop_last=False))
    return tools


def tool_specs(tools: Sequence[ToolLaunch], namespace: str) -> tuple[list[NodeSpec], list[NodeSpec]]:
    """(processes to start before the nodes, after them) for ``ros2-pilco launch``."""
    specs = [NodeSpec(t.name, [sys.executable, "-m", TOOL_MODULES[t.name], *t.arguments,
                               "--ros-args", "-r", f"__ns:={namespace}"], stop_last=t.stop_last) for t in tools]
    return [s for s in specs if s.stop_last], [s for s in specs if not s.stop_last]


def launch_file_nodes(arguments: Mapping[str, str], *, packaged_params: str) -> list[dict[str, Any]]:
    """Keyword arguments of the ``launch_ros.actions.Node`` actions the launch file starts,
    from its launch arguments (missing ones take their :data:`LAUNCH_ARGUMENTS` default)."""
    a = {name: str(arguments.get(name, default)) for name, default, _ in LAUNCH_ARGUMENTS}
    try:
        blas = int(a["blas_threads"])
    except ValueError:
        raise ValueError(f"launch argument blas_threads:={a['blas_threads']!r}: expected an integer") from None
    if a["plant_node"] not in ("plant", "bridge"):
        raise ValueError(f"launch argument plant_node:={a['plant_node']!r}: expected plant or bridge")
    names = [a["plant_node"] if n == "plant" else n for n in a["nodes"].replace(",", " ").split()]
    graph = describe(names, namespace=a["namespace"], scenario=a["scenario"],
                     sim_time=a["use_sim_time"].strip().lower(), blas_threads=blas)
    respawn = _flag("respawn", a["respawn"])
    params = a["params_file"] or packaged_params
    try:
        port = int(a["dashboard"]) if a["dashboard"].strip() else None
    except ValueError:
        raise ValueError(f"launch argument dashboard:={a['dashboard']!r}: expected a port number") from None
    tools = describe_tools(a["record"].strip() or None, port, namespace=a["namespace"], scenario=a["scenario"])
    nodes = [dict(package="ros2_pilco", executable=d.name, name=d.name, namespace=d.namespace,
                  parameters=[params, d.parameters], additional_env=d.env, ros_arguments=["--enclave", d.enclave],
                  respawn=respawn, respawn_delay=RESPAWN_DELAY, output="screen")
             for d in graph]
    ns = graph[0].namespace if graph else a["namespace"]
    return [dict(package="ros2_pilco", executable=t.name, name=t.name, namespace=ns, arguments=list(t.arguments),
                 output="screen") for t in tools] + nodes


def _pump(name: str, stream: IO[bytes], out: IO[str], lock: threading.Lock) -> None:
    for raw in iter(stream.readline, b""):
        line = raw.decode(errors="replace").rstrip("\n")
        with lock:
            out.write(f"[{name}] {line}\n")
            out.flush()
    stream.close()


class Launcher:
    """Supervise a set of node processes until a signal arrives or a node dies."""

    def __init__(self, specs: Sequence[NodeSpec], *, respawn: bool = False, respawn_delay: float = RESPAWN_DELAY,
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
        runs = list(self._running.items())
        for group in ([r for r in runs if not r[1].spec.stop_last], [r for r in runs if r[1].spec.stop_last]):
            self._stop_group(group)

    def _stop_group(self, group: list[tuple[str, _Running]]) -> None:
        for _, run in group:
            if run.proc.poll() is None:
                run.proc.send_signal(signal.SIGINT)
        deadline = time.monotonic() + self.stop_timeout
        for name, run in group:
            try:
                run.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self._say(f"{name} ignored SIGINT for {self.stop_timeout:.0f} s, killing it")
                run.proc.kill()
                run.proc.wait()
            for t in run.threads:
                t.join(timeout=2)
            self._say(f"{name} stopped (code {run.proc.returncode})")
