"""`ros2-pilco launch` over real DDS: nodes talk, SIGINT stops all cleanly, a death fails or respawns.

Also checks the parameters file documents every parameter the nodes declare, and that the
launcher keeps discovery on this host unless the environment chooses otherwise, and says so.
(The ROS launch file against this launcher: tests/packaging/test_launch_file.py.)
"""

from __future__ import annotations

import os
import re
import signal
from pathlib import Path

from rcl_interfaces.srv import GetParameters, ListParameters
from sensor_msgs.msg import JointState

from ros2_pilco.launcher import DEFAULT_PARAMS
from ros2_pilco.nodes import conversions as conv
from tests.ros.harness import VENV, NodeProcess, wait_until
from tests.ros.node_helpers import NS, set_params

ROOT = Path(__file__).resolve().parents[2]
RCLPY_BUILTIN = {"use_sim_time", "start_type_description_service"}  # declared by rclpy on every node


def _pid(proc, node: str, nth: int = 1) -> int:
    pids = re.findall(rf"\[launch\] started {node} \(pid (\d+)\)", proc.output())
    return int(pids[nth - 1]) if len(pids) >= nth else 0


def _launch(ros, *args: str, name: str = "launch"):
    return ros.start(name, "ros2-pilco", "launch", *args)


def test_launch_all_nodes_talk_params_documented_and_sigint_stops_all(ros, tmp_path):
    launch = _launch(ros, "--data-dir", str(tmp_path / "data"), "--param", "learner:auto_start=false",
                     "--param", "plant:real_time_factor=5.0")
    for n in ("plant", "controller", "monitor", "learner"):
        ros.wait_for_node(n, timeout=30)
    states = ros.subscribe(JointState, f"{NS}/joint_states", conv.SENSOR_QOS)
    wait_until(lambda: ros.node.count_subscribers(f"{NS}/effort_command") >= 2, 20, "command subscribers")
    assert set_params(ros, "controller", mode="random")[0].successful
    # the plant applies the controller's random commands: the loop is closed across processes
    states.wait_for(5, timeout=20, where=lambda m: len(m.effort) and abs(m.effort[0]) > 1e-6)

    # command-line overrides beat the parameters file
    got = ros.call(GetParameters, f"{NS}/plant/get_parameters", GetParameters.Request(names=["real_time_factor"]))
    assert got.values[0].double_value == 5.0
    assert (tmp_path / "data" / "journal.jsonl").is_file()

    text = DEFAULT_PARAMS.read_text()
    for n in ("plant", "controller", "monitor", "learner"):
        names = ros.call(ListParameters, f"{NS}/{n}/list_parameters", ListParameters.Request()).result.names
        missing = [p for p in names if p not in RCLPY_BUILTIN
                   and not re.search(rf"^\s*#?\s*{re.escape(p)}:", text, re.M)]
        assert not missing, f"{n} parameters not documented in {DEFAULT_PARAMS.name}: {missing}"
    assert launch.stop(signal.SIGINT, timeout=30) == 0, launch.output()
    out = launch.output()
    for n in ("plant", "controller", "monitor", "learner"):
        assert f"[launch] {n} stopped (code 0)" in out, out


def test_a_killed_node_fails_the_launch_and_respawn_restarts_it(ros):
    launch = _launch(ros, "--nodes", "plant", "controller")
    ros.wait_for_node("plant", timeout=30)
    pid = wait_until(lambda: _pid(launch, "plant"), 10, "plant pid")
    os.kill(pid, signal.SIGKILL)
    wait_until(lambda: not launch.alive(), 30, "launcher exit")
    assert launch.proc.returncode != 0
    assert "plant exited unexpectedly with code -9" in launch.output()
    assert "[launch] controller stopped (code 0)" in launch.output()

    respawn = _launch(ros, "--nodes", "plant", "controller", "--respawn", name="launch_respawn")
    wait_until(lambda: _pid(respawn, "plant"), 30, "plant pid")
    states = ros.subscribe(JointState, f"{NS}/joint_states", conv.SENSOR_QOS)
    states.wait_for(2, timeout=30)
    os.kill(_pid(respawn, "plant"), signal.SIGKILL)
    wait_until(lambda: "respawned plant (1/20)" in respawn.output(), 30, "respawn")
    new_pid = wait_until(lambda: _pid(respawn, "plant", 2), 10, "new plant pid")
    assert new_pid != _pid(respawn, "plant") and respawn.alive()
    fresh = ros.subscribe(JointState, f"{NS}/joint_states", conv.SENSOR_QOS)
    fresh.wait_for(3, timeout=30)  # the old plant is dead: these come from the respawned one
    assert respawn.stop(signal.SIGINT, timeout=30) == 0, respawn.output()


def test_launcher_caps_blas_threads_per_node_unless_the_environment_sets_them(monkeypatch):
    import io
    import sys

    from ros2_pilco.launcher import Launcher, NodeSpec, node_specs

    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    monkeypatch.setenv("OMP_NUM_THREADS", "3")  # the user's own setting wins
    spec = node_specs(["plant"], namespace="/pilco", params_file=None, blas_threads=1)[0]
    assert spec.env.get("OPENBLAS_NUM_THREADS") == "1" and "OMP_NUM_THREADS" not in spec.env
    assert node_specs(["plant"], namespace="/pilco", params_file=None, blas_threads=0)[0].env == {}
    probe = "import os; print('threads', os.environ['OPENBLAS_NUM_THREADS'], os.environ['OMP_NUM_THREADS'])"
    out = io.StringIO()
    rc = Launcher([NodeSpec("probe", [sys.executable, "-c", probe], spec.env)], out=out).run()
    assert rc == 1  # the probe exits, which the launcher reports as an unexpected exit
    assert "[probe] threads 1 3" in out.getvalue(), out.getvalue()


def test_ctrl_c_while_a_node_is_still_starting_exits_cleanly(ros):
    """SIGINT during the node's imports (seconds on a loaded machine) or right after: exit 0,
    no traceback, as a launcher stopping a half-started system expects."""
    import subprocess
    import sys
    import time

    for node, delay in (("controller", 0.2), ("learner", 0.6)):
        proc = subprocess.Popen([sys.executable, "-m", "ros2_pilco.nodes.start", node, "--ros-args",
                                 "-r", "__ns:=/pilco"], env=ros.env, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
        assert proc.returncode == 0, out[-2000:]
        assert "Traceback" not in out, out[-2000:]
    bad = subprocess.run([sys.executable, "-m", "ros2_pilco.nodes.start", "planet"], env=ros.env,
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "unknown node 'planet'" in bad.stderr


def test_ctrl_c_inside_a_c_extensions_initialisation_still_exits_0(tmp_path):
    """A SIGINT 0.2 s into a node's start can land while rclpy's pybind11 module initialises;
    an exception raised by the handler then comes out as ``ImportError: initialization
    failed`` and exit code 1. This module does what pybind11 does (any
    exception raised during its initialisation becomes an ImportError), with the interrupt
    sent from inside it, so the race happens every time."""
    import subprocess
    import sys
    import textwrap

    (tmp_path / "ext_like.py").write_text(textwrap.dedent("""
        import os, signal, time
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(5)
        except BaseException as exc:
            raise ImportError("initialization failed") from exc
    """))
    script = ("import sys; sys.path.insert(0, sys.argv[1]); from ros2_pilco.nodes import start; "
              "start.import_interruptibly('ext_like'); print('import finished'); sys.exit(3)")
    run = subprocess.run([sys.executable, "-c", script, str(tmp_path)], capture_output=True, text=True,
                         timeout=60)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "Traceback" not in run.stderr and "import finished" not in run.stdout, run.stdout + run.stderr


def _environ_of(pid: int) -> dict[str, str]:
    raw = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
    return dict(item.decode().split("=", 1) for item in raw if b"=" in item)


def test_launch_keeps_discovery_on_this_host_unless_the_environment_chooses_and_names_the_domain(ros):
    from ros2_pilco.launcher import discovery_defaults, network_summary

    env = {k: v for k, v in ros.env.items() if k != "ROS_AUTOMATIC_DISCOVERY_RANGE"}
    exe = str(VENV / "bin" / "ros2-pilco")
    launch = NodeProcess("launch_default", [exe, "launch", "--nodes", "plant"], env,
                         ros.tmp / "launch_default.log").start()
    ros.processes.append(launch)
    domain = ros.env["ROS_DOMAIN_ID"]
    wait_until(lambda: _pid(launch, "plant"), 30, "plant pid")
    out = launch.output()
    assert (f"DDS domain ROS_DOMAIN_ID={domain}, discovery LOCALHOST (this launcher's default; export "
            "ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET to reach other hosts)") in out, out
    assert _environ_of(_pid(launch, "plant"))["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    ros.subscribe(JointState, f"{NS}/joint_states", conv.SENSOR_QOS).wait_for(2, timeout=30)  # found on localhost
    assert launch.stop(signal.SIGINT, timeout=30) == 0, launch.output()

    # the user's choice is kept (OFF: no discovery at all, so this test sends nothing off the host)
    chosen = NodeProcess("launch_off", [exe, "launch", "--nodes", "plant"],
                         dict(env, ROS_AUTOMATIC_DISCOVERY_RANGE="OFF"), ros.tmp / "launch_off.log").start()
    ros.processes.append(chosen)
    wait_until(lambda: _pid(chosen, "plant"), 30, "plant pid")
    assert "discovery OFF (from the environment)" in chosen.output(), chosen.output()
    assert _environ_of(_pid(chosen, "plant"))["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "OFF"
    assert chosen.stop(signal.SIGINT, timeout=30) == 0, chosen.output()

    assert discovery_defaults({"ROS_LOCALHOST_ONLY": "0"}) == {}  # the older variable is a choice too
    assert discovery_defaults({}) == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    assert network_summary({}) == "DDS domain ROS_DOMAIN_ID=0 (unset), discovery SUBNET (the ROS 2 default)"
