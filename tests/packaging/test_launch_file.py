"""`ros2 launch ros2_pilco ros2_pilco.launch.py` and `ros2-pilco launch` start the same graph.

Both come from one description (``ros2_pilco.launcher.describe``): the launch file turns it
into ``launch_ros`` Node actions with ``launch_file_nodes``, the project's launcher into
command lines. ``launch``/``launch_ros`` are not on PyPI, so the launch file itself is checked
by reading it (it builds its actions from the shared description and nothing else) and the
graph it starts is compared through ``launch_file_nodes``, the function it calls.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from ros2_pilco.cli import build_parser, launch_specs
from ros2_pilco.launcher import (
    DEFAULT_PARAMS,
    LAUNCH_ARGUMENTS,
    NODE_MODULES,
    RESPAWN_DELAY,
    TOOL_MODULES,
    Launcher,
    launch_file_nodes,
)
from ros2_pilco.telemetry.cli import launch_specs as tool_launch_specs

ROOT = Path(__file__).resolve().parents[2]
LAUNCH_FILE = ROOT / "launch" / "ros2_pilco.launch.py"
SHARE_PARAMS = "/ws/install/ros2_pilco/share/ros2_pilco/config/pilco.yaml"  # what the launch file passes


def from_command_line(argv: list[str]) -> dict:
    """What one `ros2-pilco launch` command line starts: {node: (namespace, enclave, params file, -p values)}."""
    graph = {}
    for spec in launch_specs(build_parser().parse_args(["launch", *argv])):
        a = spec.argv
        assert a[1:4] == ["-m", "ros2_pilco.nodes.start", spec.name] and a[4] == "--ros-args", a
        ns = enclave = params = None
        values = {}
        i = 5
        while i < len(a):
            flag, arg = a[i], a[i + 1]
            if flag == "-r" and arg.startswith("__ns:="):
                ns = arg.split(":=", 1)[1]
            elif flag == "--enclave":
                enclave = arg
            elif flag == "--params-file":
                params = arg
            elif flag == "-p":
                key, value = arg.split(":=", 1)
                values[key] = yaml.safe_load(value)  # as rcl reads -p values
            else:
                raise AssertionError(f"unexpected argument {flag} {arg} in {a}")
            i += 2
        graph[spec.name] = (ns, enclave, params, values, spec.env)
    return graph


def from_launch_file(arguments: dict[str, str]) -> dict:
    graph = {}
    for kw in launch_file_nodes(arguments, packaged_params=SHARE_PARAMS):
        assert kw["package"] == "ros2_pilco" and kw["executable"] == kw["name"]
        if kw["name"] in TOOL_MODULES:
            continue  # the recorder and the dashboard: test_record_and_dashboard_are_the_same_tools_in_both
        assert kw["ros_arguments"][0] == "--enclave" and len(kw["ros_arguments"]) == 2
        params_file, values = kw["parameters"]
        graph[kw["name"]] = (kw["namespace"], kw["ros_arguments"][1], params_file, values, kw["additional_env"])
    return graph


def same_graph(cli: dict, launch: dict, *, packaged: bool) -> None:
    assert list(cli) == list(launch), "different node sets"
    for name in cli:
        ns, enclave, params, values, env = cli[name]
        lns, lenclave, lparams, lvalues, lenv = launch[name]
        assert (ns, enclave, values, env) == (lns, lenclave, lvalues, lenv), name
        if packaged:  # the packaged parameters file: ros2_pilco/config/pilco.yaml, installed into share/
            assert Path(params) == DEFAULT_PARAMS and lparams == SHARE_PARAMS
        else:
            assert params == lparams


def test_with_their_defaults_both_start_the_four_nodes_on_simulated_time():
    cli, launch = from_command_line([]), from_launch_file({})
    same_graph(cli, launch, packaged=True)
    assert list(cli) == ["plant", "controller", "monitor", "learner"]
    for name, (ns, enclave, _, values, _) in cli.items():
        assert ns == "/pilco" and enclave == f"/pilco/{name}"
        assert values == {"scenario": "cartpole", "use_sim_time": True}
    for kw in launch_file_nodes({}, packaged_params=SHARE_PARAMS):
        assert kw["respawn"] is False and kw["respawn_delay"] == RESPAWN_DELAY and kw["output"] == "screen"


@pytest.mark.parametrize("argv, arguments, sim_time", [
    (["--nodes", "controller", "monitor", "learner", "--namespace", "/robot", "--scenario", "pendulum",
      "--blas-threads", "0", "--params", "/etc/pilco.yaml"],
     {"nodes": "controller monitor learner", "namespace": "/robot", "scenario": "pendulum", "blas_threads": "0",
      "params_file": "/etc/pilco.yaml"}, False),  # a real robot: no simulated plant, wall time
    (["--nodes", "plant", "controller", "--sim-time", "false", "--blas-threads", "2"],
     {"nodes": "plant controller", "use_sim_time": "false", "blas_threads": "2"}, False),
    (["--nodes", "controller", "--sim-time", "true"], {"nodes": "controller", "use_sim_time": "true"}, True),
    (["--plant-node", "bridge", "--scenario", "robot.yaml"], {"plant_node": "bridge", "scenario": "robot.yaml"},
     False),  # the bridge in the plant's place: a robot on wall time
])
def test_the_same_choices_give_the_same_graph(argv, arguments, sim_time, monkeypatch):
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    cli, launch = from_command_line(argv), from_launch_file(arguments)
    same_graph(cli, launch, packaged="params_file" not in arguments)
    assert all(values["use_sim_time"] is sim_time for _, _, _, values, _ in cli.values())


def test_every_launch_argument_defaults_to_the_launchers_default():
    args = build_parser().parse_args(["launch"])
    cli_default = {"namespace": args.namespace, "scenario": args.scenario, "nodes": " ".join(args.nodes),
                   "use_sim_time": args.sim_time, "respawn": str(args.respawn).lower(),
                   "blas_threads": str(args.blas_threads), "params_file": args.params or "",
                   "plant_node": args.plant_node, "record": args.record or "",
                   "dashboard": "" if args.dashboard is None else str(args.dashboard)}
    assert {name: default for name, default, _ in LAUNCH_ARGUMENTS} == cli_default
    assert Launcher([]).respawn_delay == RESPAWN_DELAY


def test_record_and_dashboard_are_the_same_tools_in_both():
    argv = ["--record", "run.mcap", "--dashboard", "9000", "--namespace", "/robot", "--scenario", "pendulum"]
    first, last = tool_launch_specs(build_parser().parse_args(["launch", *argv]))
    assert [s.name for s in first] == ["recorder"] and [s.name for s in last] == ["dashboard"]
    cli = {s.name: (s.argv[2], s.argv[3:s.argv.index("--ros-args")]) for s in first + last}
    arguments = {"record": "run.mcap", "dashboard": "9000", "namespace": "/robot", "scenario": "pendulum"}
    launch = {kw["name"]: (TOOL_MODULES[kw["executable"]], kw["arguments"])
              for kw in launch_file_nodes(arguments, packaged_params=SHARE_PARAMS) if kw["name"] in TOOL_MODULES}
    assert cli == launch
    assert launch_file_nodes({}, packaged_params=SHARE_PARAMS)[0]["name"] == "plant"  # no tools by default


def test_bad_launch_arguments_are_clear_errors():
    with pytest.raises(ValueError, match="unknown node 'planet'"):
        launch_file_nodes({"nodes": "planet"}, packaged_params=SHARE_PARAMS)
    with pytest.raises(ValueError, match="use_sim_time"):
        launch_file_nodes({"use_sim_time": "sometimes"}, packaged_params=SHARE_PARAMS)
    with pytest.raises(ValueError, match="respawn"):
        launch_file_nodes({"respawn": "often"}, packaged_params=SHARE_PARAMS)


def test_the_launch_file_builds_its_actions_from_the_shared_description_only():
    tree = ast.parse(LAUNCH_FILE.read_text(), filename=str(LAUNCH_FILE))
    compile(tree, str(LAUNCH_FILE), "exec")
    assert any(isinstance(n, ast.FunctionDef) and n.name == "generate_launch_description" for n in tree.body)
    shared = {a.name for n in tree.body if isinstance(n, ast.ImportFrom) and n.module == "ros2_pilco.launcher"
              for a in n.names}
    assert {"LAUNCH_ARGUMENTS", "launch_file_nodes"} <= shared
    calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call) and isinstance(n.func, ast.Name)]
    nodes = [c for c in calls if c.func.id == "Node"]
    assert len(nodes) == 1 and not nodes[0].args and [k.arg for k in nodes[0].keywords] == [None], \
        "the launch file's only Node action is Node(**kwargs) from launch_file_nodes"
    declares = [c for c in calls if c.func.id == "DeclareLaunchArgument"]
    assert len(declares) == 1, "launch arguments come from LAUNCH_ARGUMENTS"
    loops = [g for g in ast.walk(tree) if isinstance(g, ast.comprehension)]
    assert {ast.unparse(g.iter).split("(")[0] for g in loops} == {"LAUNCH_ARGUMENTS", "launch_file_nodes"}
    docstring = ast.get_docstring(tree)
    literals = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)}
    assert not (literals - {docstring}) & set(NODE_MODULES), "node names come from the shared description"


def test_colcon_installs_the_launch_file_parameters_and_node_executables():
    """setup.py's data files (as colcon's ament_python build reads them) put the launch file,
    the parameters file the launch file loads and `ros2 run`'s executables where ROS looks."""
    probe = ("from distutils.core import run_setup; "
             "print(repr(run_setup('setup.py', script_args=('--dry-run',), stop_after='config').data_files))")
    out = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, check=True)
    data = {dest: set(files) for dest, files in ast.literal_eval(out.stdout.strip().splitlines()[-1])}
    assert data["share/ros2_pilco/launch"] == {"launch/ros2_pilco.launch.py"}
    assert "ros2_pilco/config/pilco.yaml" in data["share/ros2_pilco/config"]
    assert DEFAULT_PARAMS == ROOT / "ros2_pilco" / "config" / "pilco.yaml"
    assert data["lib/ros2_pilco"] == {f"resource/nodes/{n}" for n in (*NODE_MODULES, *TOOL_MODULES)}
    assert data["share/ament_index/resource_index/packages"] == {"resource/ros2_pilco"}
    assert data["share/ros2_pilco"] == {"package.xml"}
    assert data["share/ros2_pilco/security"] == {"security/ros2_pilco_policy.xml"}
    for n in NODE_MODULES:
        script = ROOT / "resource" / "nodes" / n
        assert script.stat().st_mode & 0o111, f"{script} is not executable"
        assert f'start("{n}")' in script.read_text()
    for n, module in TOOL_MODULES.items():
        script = ROOT / "resource" / "nodes" / n
        assert script.stat().st_mode & 0o111 and f"from {module} import main" in script.read_text(), script
