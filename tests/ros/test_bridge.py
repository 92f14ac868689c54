"""The robot bridge over real DDS, against a stand-in robot in its own process (robot_sim.py):
sampling on the learning clock, the joint_states contract, forwarding with the hard limit,
stopping on stale state and on a command timeout, routine and operator resets."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from ros2_pilco_msgs.msg import LearnerStatus
from ros2_pilco_msgs.srv import ResetEpisode
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, UInt64MultiArray
from std_srvs.srv import Trigger

from ros2_pilco.core.config.scenario import load_scenario
from ros2_pilco.core.storage.learner_store import load_trial
from ros2_pilco.nodes import conversions as conv
from tests.ros.harness import wait_until
from tests.ros.node_helpers import (
    NS,
    ROBOT_COMMAND_TOPIC,
    ROBOT_STATE_TOPIC,
    axis_scenario,
    bridge_params,
    diag,
    set_params,
    start_node,
)

DT_NS = 100_000_000


def _stamp(m) -> int:
    return conv.ns_from_stamp(m.header.stamp)


def _set_robot(ros, **values) -> None:
    req = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
    assert all(r.successful for r in ros.call(SetParameters, "/test_robot/set_parameters", req).results)


class ProbeController:
    """Answers every joint_states sample with the next value of ``values`` on effort_command."""

    def __init__(self, ros, values):
        self.pub = ros.node.create_publisher(Float64MultiArray, f"{NS}/effort_command", conv.SENSOR_QOS)
        self.values, self.i = list(values), 0
        self.sent: dict[int, float] = {}  # sample stamp -> the command answering it
        self.on = threading.Event()
        self.on.set()
        ros.node.create_subscription(JointState, f"{NS}/joint_states", self._answer, conv.SENSOR_QOS)

    def _answer(self, msg: JointState) -> None:
        if self.on.is_set():
            u = self.values[self.i % len(self.values)]
            self.i += 1
            self.sent[_stamp(msg)] = u
            self.pub.publish(conv.command_msg(np.array([u])))


def test_bridge_contract_limit_stale_state_command_timeout_and_routine_reset(ros, tmp_path):
    scn_path = axis_scenario(tmp_path)
    load_scenario(scn_path)  # the scenario is valid
    robot = ros.start("robot", python_module="tests.ros.robot_sim")
    # reliable and deep: the test must see every state the robot sent, not a best-effort subset
    robot_states = ros.subscribe(JointState, ROBOT_STATE_TOPIC, conv.RECORD_QOS)
    robot_cmds = ros.subscribe(Float64MultiArray, ROBOT_COMMAND_TOPIC, conv.ROBOT_COMMAND_QOS)
    states = ros.subscribe(JointState, f"{NS}/joint_states", conv.SENSOR_QOS)
    index = ros.subscribe(UInt64MultiArray, f"{NS}/plant/sample_index", conv.SENSOR_QOS)
    diags = ros.subscribe(DiagnosticArray, "/diagnostics", conv.STATUS_QOS)
    robot_states.wait_for(1, timeout=30)  # matched with the robot before the bridge takes its first state
    bridge = start_node(ros, "bridge", params=bridge_params(scn_path, command_timeout=0.5, diagnostics_period=0.2))
    probe = ProbeController(ros, [3.0, -2.0, 1e6, 0.5, -1e6])
    wait_until(lambda: ros.node.count_subscribers(f"{NS}/effort_command") >= 1, 30, "the bridge's subscription")
    first = len(states.wait_for(1, timeout=30))
    msgs = states.wait_for(first + 60, timeout=30)[first:first + 60]

    # the joint_states contract: the scenario's joints only, stamps k dt, one sample per dt
    assert all(list(m.name) == ["linear_axis"] and len(m.position) == len(m.velocity) == 1 for m in msgs)
    stamps = np.array([_stamp(m) for m in msgs])
    steps = np.diff(stamps)
    assert np.all(stamps % DT_NS == 0) and np.all(steps > 0) and np.all(steps % DT_NS == 0)
    assert np.mean(steps == DT_NS) > 0.9, steps  # a tick late by more than dt / 2 leaves a gap
    wall = states.stamps[first + 59] - states.stamps[first]
    assert abs(wall / ((stamps[-1] - stamps[0]) * 1e-9) - 1) < 0.05, "the learning clock keeps wall time"
    idx = {int(m.data[2]): int(m.data[0]) for m in index.snapshot()}
    assert all(idx[s] == s // DT_NS for s in stamps if s in idx)
    # each sample is a state the robot measured (the newest before the tick), noise and all
    def unmeasured():
        measured = {round(m.position[list(m.name).index("linear_axis")], 12) for m in robot_states.snapshot()}
        return [m.position[0] for m in msgs if round(m.position[0], 12) not in measured]

    # the robot's newest state may still be on its way to the test when the sample arrives
    wait_until(lambda: not unmeasured(), 5, "every sample among the robot's states")
    # effort = the command applied over the step that ended at the sample, clamped: the answer
    # to the sample before, blended with the one before it for the time it took to arrive (a
    # few ms; on a loaded machine more, and an answer later than the next sample counts there)
    clamp = {3.0: 3.0, -2.0: -2.0, 1e6: 10.0, 0.5: 0.5, -1e6: -10.0}
    answers = [clamp[probe.sent[a]] if a in probe.sent else None for a in stamps]
    pairs, within = [], []
    for i, b in enumerate(msgs[4:], start=4):
        recent = [a for a in answers[i - 4:i] if a is not None]
        if len(b.effort) and answers[i - 1] is not None:
            pairs.append((answers[i - 1], b.effort[0]))
            within.append(min(recent) - 1e-9 <= b.effort[0] <= max(recent) + 1e-9)
    assert len(pairs) >= 40 and all(within), (pairs, within)
    assert np.corrcoef(np.array(pairs).T)[0, 1] > 0.3, pairs
    assert all(abs(m.effort[0]) <= 10.0 for m in msgs if len(m.effort))
    sent_to_robot = [v for m in robot_cmds.snapshot() for v in m.data]
    assert max(np.abs(sent_to_robot)) == 10.0 and 10.0 in sent_to_robot and -10.0 in sent_to_robot

    # the robot's driver stops publishing: no samples, zero effort every dt, diagnostics say stale
    seen = len(diag(diags, f"{NS}/bridge"))
    _set_robot(ros, publish=False)
    last = _stamp(states.wait_for(1)[-1])
    wait_until(lambda: [d for d in diag(diags, f"{NS}/bridge")[seen:] if d["stale"] == "True"], 10,
               "stale diagnostics")
    n_cmd = len(robot_cmds)
    robot_cmds.wait_for(n_cmd + 5, timeout=10)
    assert all(list(m.data) == [0.0] for m in robot_cmds.snapshot()[n_cmd + 1:n_cmd + 5])
    n_states = len(states)
    time.sleep(1.0)
    assert len(states) <= n_states + 1, "no samples while the state is stale"
    _set_robot(ros, publish=True)
    resumed = states.wait_for(1, timeout=10, where=lambda m: _stamp(m) > last + 10 * DT_NS)[0]
    assert list(resumed.effort) == [], "the gap ends the episode: the next sample starts a new one"
    assert "robot state stale" in bridge.output() and "robot state is fresh again" in bridge.output()

    # the controller goes quiet: after command_timeout the bridge sends zero effort every dt
    timeouts = bridge.output().count("no effort_command for 0.5 s: stop commanding (zero)")
    states.wait_for(len(states) + 3, timeout=10)  # commands flow again since the stale period
    probe.on.clear()
    wait_until(lambda: bridge.output().count("no effort_command for 0.5 s: stop commanding (zero)") > timeouts,
               10, "the command timeout")
    quiet = states.wait_for(len(states) + 3, timeout=10)[-1:]  # a whole step after the zero command
    assert all(list(m.effort) == [0.0] for m in quiet) and list(robot_cmds.last().data) == [0.0], \
        ([list(m.effort) for m in quiet], list(robot_cmds.last().data))

    # a routine reset: homing, settling, then the episode's first sample (empty effort) is answered
    probe.values, probe.i = [5.0], 0
    probe.on.set()
    wait_until(lambda: abs(states.last().position[0]) > 1.0, 20, "the axis pushed away from home")
    t0 = time.monotonic()
    reply = ros.call(ResetEpisode, f"{NS}/plant/reset", ResetEpisode.Request(reason="test"), timeout=30)
    took = time.monotonic() - t0
    assert reply.success, reply.message
    episode, k0, stamp0 = conv.episode_from_response(reply, DT_NS)
    start = states.wait_for(1, where=lambda m: _stamp(m) == stamp0)[0]
    assert list(start.effort) == [] and list(start.position) == [reply.initial_state[0]]
    assert abs(reply.initial_state[0]) < 0.05 and reply.initial_state_in_distribution, reply
    before = [m for m in states.snapshot() if _stamp(m) < stamp0]
    assert stamp0 - _stamp(before[-1]) >= 5 * DT_NS, "no samples while the robot homed and settled"
    assert "homing to x = 0 started" in robot.output() and episode >= 2 and 0.5 < took < 15, (episode, took)
    after = states.wait_for(3, where=lambda m: _stamp(m) > stamp0)
    assert [len(m.effort) for m in after[:3]] == [1, 1, 1]

    # everything that bounds what reaches the robot is fixed at start-up
    for name, value in (("max_effort", [1e6]), ("stop_action", "hold"), ("command_timeout", 0.0),
                        ("stale_timeout", 100.0)):
        res = set_params(ros, "bridge", **{name: value})[0]
        assert not res.successful and "read-only" in res.reason, (name, res.reason)

    d = wait_until(lambda: [v for v in diag(diags, f"{NS}/bridge") if int(v["resets"]) >= 1
                            and v["reset_state"] == "idle"], 10, "diagnostics after the reset")[-1]
    assert int(d["clamped_commands"]) >= 10 and int(d["stale_ticks"]) >= 5 and d["resets_failed"] == "0"
    figures = {k: float(d[k]) for k in ("latency_command_ms_p50", "latency_command_ms_p99", "latency_sample_ms_p50",
                                        "latency_sample_ms_p99", "latency_state_ms_p50", "latency_state_ms_p99")}
    print("bridge latency: " + json.dumps(figures))
    assert 0 < figures["latency_command_ms_p50"] <= figures["latency_command_ms_p99"]
    assert 0 < figures["latency_state_ms_p50"] <= figures["latency_state_ms_p99"]
    assert 0 < figures["latency_sample_ms_p50"] <= figures["latency_sample_ms_p99"]
    assert bridge.stop() == 0, bridge.output()
    assert robot.stop() == 0, robot.output()
    assert "beyond the hardware limit" not in robot.output()


def test_operator_reset_waits_for_a_person_and_the_learner_shows_it(ros, tmp_path):
    scn_path = axis_scenario(tmp_path, **{"plant.reset": {"mode": "operator"}})
    robot = ros.start("robot", python_module="tests.ros.robot_sim")
    bridge = start_node(ros, "bridge", params=bridge_params(scn_path, diagnostics_period=0.2))
    diags = ros.subscribe(DiagnosticArray, "/diagnostics", conv.STATUS_QOS)
    status = ros.subscribe(LearnerStatus, f"{NS}/learner/status", conv.STATUS_QOS)
    common = {"scenario": str(scn_path)}
    ctrl = start_node(ros, "controller", params=common)
    learner = start_node(ros, "learner", params={**common, "data_dir": str(tmp_path / "data"), "max_trials": 0,
                                                 "status_period": 0.2})
    waiting = status.wait_for(1, timeout=90, where=lambda m: m.phase == "waiting_for_reset")[-1]
    assert waiting.session == 1 and "operator reset: confirm with `ros2-pilco confirm-reset`" in waiting.message
    wait_until(lambda: [d for d in diag(diags, f"{NS}/bridge") if d["reset_state"] == "waiting_for_operator"], 10,
               "the bridge waiting for the operator")
    assert "reset: waiting for the operator to bring the robot to its initial state" in bridge.output()
    time.sleep(2.0)
    assert status.last().phase == "waiting_for_reset", "nothing moves until someone confirms"

    confirm = ros.start("confirm", "ros2-pilco", "confirm-reset")
    wait_until(lambda: not confirm.alive(), 60, "confirm-reset")
    assert confirm.stop() == 0 and "confirmed: episode" in confirm.output(), confirm.output()

    def operator() -> LearnerStatus | None:  # a trial with a gap is repeated: the operator confirms again
        last = status.last()
        if last is not None and last.phase == "operating":
            return last
        states = diag(diags, f"{NS}/bridge")
        if states and states[-1]["reset_state"] == "waiting_for_operator":
            ros.call(Trigger, f"{NS}/bridge/confirm_reset", Trigger.Request())
        return None

    done = wait_until(operator, 120, "the random trial", interval=0.5)
    assert done.trial == 1 and len(done.trial_costs) == 1
    phases = [m.phase for m in status.snapshot()]
    assert phases.index("waiting_for_reset") < phases.index("random_trial", phases.index("waiting_for_reset"))
    obs, act, meta = load_trial(tmp_path / "data" / "trials" / "s001_t000_random.npz")
    assert obs.shape == (41, 2) and act.shape == (40, 1) and np.all(np.abs(act) <= 10.0) and np.std(act) > 1.0
    # the random trial was driven through the bridge: the axis moved
    assert np.ptp(obs[:, 0]) > 0.1

    # every bridge parameter is documented in the packaged parameters file
    import re

    from rcl_interfaces.srv import ListParameters

    from ros2_pilco.launcher import DEFAULT_PARAMS

    text = DEFAULT_PARAMS.read_text().split("/**/bridge:")[1]
    names = ros.call(ListParameters, f"{NS}/bridge/list_parameters", ListParameters.Request()).result.names
    missing = [n for n in names if n not in ("use_sim_time", "start_type_description_service")
               and not re.search(rf"^\s*#?\s*{re.escape(n)}:", text, re.M)]
    assert not missing, f"bridge parameters not documented in {DEFAULT_PARAMS.name}: {missing}"

    again = ros.start("confirm2", "ros2-pilco", "confirm-reset")
    wait_until(lambda: not again.alive(), 60, "confirm-reset")
    assert again.stop() == 1 and "no reset is waiting for confirmation (reset state: idle)" in again.output()
    for p in (learner, ctrl):
        assert p.stop() == 0, p.output()

    # Ctrl-C while a reset waits for the operator: the caller gets a failed answer, the bridge exits 0
    answer: dict = {}
    caller = threading.Thread(target=lambda: answer.update(reply=ros.call(
        ResetEpisode, f"{NS}/plant/reset", ResetEpisode.Request(reason="interrupted"), timeout=30)))
    caller.start()
    wait_until(lambda: "reset (interrupted): operator" in bridge.output(), 10, "the interrupted reset")
    assert bridge.stop() == 0, bridge.output()
    caller.join(30)
    reply = answer["reply"]
    assert not reply.success and reply.message == "the bridge is shutting down", reply
    assert robot.stop() == 0, robot.output()


def test_a_robot_that_is_not_the_projects_plant_learns_its_task_through_the_bridge(ros, tmp_path):
    """The stand-in robot (its own process, its own physics, 50 Hz, other joint names, measured
    effort, homing Trigger) behind the bridge; the unchanged controller, monitor and learner run
    on a scenario that describes it as an external plant, and learn to move the axis to x = 1."""
    scn_path = axis_scenario(tmp_path)
    scn = load_scenario(scn_path)
    assert scn.plant.external and scn.plant.model is None  # nothing in the graph can simulate it
    robot = ros.start("robot", python_module="tests.ros.robot_sim")
    robot_cmds = ros.subscribe(Float64MultiArray, ROBOT_COMMAND_TOPIC, conv.ROBOT_COMMAND_QOS)
    status = ros.subscribe(LearnerStatus, f"{NS}/learner/status", conv.STATUS_QOS)
    diags = ros.subscribe(DiagnosticArray, "/diagnostics", conv.STATUS_QOS)
    t0 = time.monotonic()
    launch = ros.start("launch", "ros2-pilco", "launch", "--scenario", str(scn_path), "--plant-node", "bridge",
                       "--data-dir", str(tmp_path / "data"),
                       "--param", f"bridge:robot.state_topic={ROBOT_STATE_TOPIC}",
                       "--param", f"bridge:robot.command_topic={ROBOT_COMMAND_TOPIC}",
                       "--param", "bridge:stale_timeout=0.5", "--param", "learner:status_period=0.2",
                       # a trial with a gap (the Python robot stalled on a loaded machine) is repeated
                       "--param", "learner:max_trial_retries=10")
    done = status.wait_for(1, timeout=420, where=lambda m: m.phase in ("operating", "error"))[-1]
    minutes = (time.monotonic() - t0) / 60
    assert done.phase == "operating" and done.session == 1, done
    names = ros.node.get_node_names()
    assert {"bridge", "controller", "monitor", "learner"} <= set(names) and "plant" not in names
    policy_trials = len(done.trial_costs) - scn.learning.initial_random_trials
    print("robot learning: " + json.dumps({"solved": done.solved, "policy_trials_to_solve": policy_trials,
                                           "trial_costs": [round(c, 2) for c in done.trial_costs],
                                           "minutes": round(minutes, 2)}))
    assert done.solved and policy_trials <= scn.learning.max_trials, done
    # the learner's last trial solved the task on the robot: x within 0.1 of 1 over the last second
    last = sorted((tmp_path / "data" / "trials").glob("s001_t*_policy.npz"))[-1]
    obs, act, meta = load_trial(last)
    assert meta["solved"] and np.all(np.abs(obs[-11:, 0] - 1.0) < 0.1), obs[-11:, 0]
    assert max(abs(v) for m in robot_cmds.snapshot() for v in m.data) <= 10.0
    assert "beyond the hardware limit" not in robot.output()
    d = diag(diags, f"{NS}/bridge")[-1]
    assert int(d["resets"]) >= len(done.trial_costs) and d["resets_failed"] == "0", d
    figures = {k: float(d[k]) for k in ("latency_command_ms_p50", "latency_command_ms_p99", "latency_sample_ms_p50",
                                        "latency_sample_ms_p99", "latency_state_ms_p50", "latency_state_ms_p99")}
    print("bridge latency (learning run): " + json.dumps(figures))
    assert launch.stop(timeout=30) == 0, launch.output()
    assert robot.stop() == 0, robot.output()


def test_the_bridge_is_installed_like_the_other_nodes(ros, tmp_path):
    """`ros2-pilco-bridge`, `ros2 run ros2_pilco bridge` (resource/nodes/bridge) and the launcher
    start the same node; a scenario it cannot use ends it with one clear line (code 2)."""
    import os
    from pathlib import Path

    from ros2_pilco.launcher import NODE_MODULES
    from ros2_pilco.nodes.start import NODES

    root = Path(__file__).resolve().parents[2]
    exe = root / "resource" / "nodes" / "bridge"
    assert os.access(exe, os.X_OK) and 'start("bridge")' in exe.read_text()
    assert "ros2-pilco-bridge = ros2_pilco.nodes.start:bridge" in (root / "setup.cfg").read_text()
    assert "bridge" in NODES and NODE_MODULES["bridge"] == "ros2_pilco.nodes.bridge"
    bad = axis_scenario(tmp_path, **{"plant.reset": {"mode": "operator"}})
    for name, args in (("script", ("ros2-pilco-bridge",)), ("ros2_run", ("python", str(exe)))):
        node = ros.start(name, *args, "--ros-args", "-r", f"__ns:={NS}", "-p", f"scenario:={bad}",
                         "-p", "max_effort:=[50.0]")
        wait_until(lambda: not node.alive(), 60, f"{name} to exit")
        out = node.output()
        assert node.stop() == 2 and "Traceback" not in out, out
        assert "parameter max_effort: max_effort [50.0] is above the scenario's plant.max_effort [10.0]" in out, out
