"""Plant node over real DDS: real-time rate, lockstep stepping, reset, watchdog, run-time noise."""

from __future__ import annotations

import threading
import time

import numpy as np
from ros2_pilco_msgs.srv import ResetEpisode
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, UInt64MultiArray

from ros2_pilco.core.config.scenario import load_scenario
from ros2_pilco.core.sim.plants import make_plant, simulate_step
from ros2_pilco.nodes import conversions as conv
from tests.ros.harness import wait_until
from tests.ros.node_helpers import NS, eps_pairs, set_params, set_params_atomically, start_node

SCN = load_scenario("cartpole")
JM = conv.JointMap.for_scenario(load_scenario("cartpole"))
DT_NS = conv.dt_ns(SCN.dt)


def _state(msg: JointState) -> np.ndarray:
    return conv.sample_from_joint_state(JM, msg).state


def test_realtime_rate_reset_and_watchdog(ros):
    plant = start_node(ros, "plant", params={"command_timeout": 0.3})
    states = ros.subscribe(JointState, f"{NS}/joint_states", conv.SENSOR_QOS)
    truth = ros.subscribe(JointState, f"{NS}/ground_truth", conv.SENSOR_QOS)
    index = ros.subscribe(UInt64MultiArray, f"{NS}/plant/sample_index", conv.SENSOR_QOS)
    ros.wait_for_node("plant")
    first = len(states.wait_for(1))
    msgs = states.wait_for(first + 15)[first:]
    stamps = np.array([conv.ns_from_stamp(m.header.stamp) for m in msgs])
    assert np.all(np.diff(stamps) == DT_NS), "stamps are consecutive multiples of dt"
    wall = np.diff(states.stamps[first:first + 15])
    assert abs(np.mean(wall) - SCN.dt) < 0.015, f"mean wall period {np.mean(wall):.4f} s, want {SCN.dt}"
    # no command yet: the watchdog applies zero force
    assert all(list(m.effort) == [0.0, 0.0] for m in msgs)
    idx = {int(m.data[2]): int(m.data[0]) for m in index.wait_for(10)}
    assert all(idx[s] == s // DT_NS for s in stamps if s in idx), "sample index = stamp / dt"

    # reset: an episode-start sample (empty effort) at the announced stamp, state ~ N(mu0, Sigma0)
    resp = ros.call(ResetEpisode, f"{NS}/plant/reset", ResetEpisode.Request(reason="test"))
    assert resp.success, resp.message
    episode, k0, stamp0 = conv.episode_from_response(resp, DT_NS)
    assert episode == 1 and stamp0 == k0 * DT_NS and f"episode 1 starts at sample {k0}" in resp.message
    start = truth.wait_for(1, where=lambda m: conv.ns_from_stamp(m.header.stamp) == stamp0)[0]
    assert list(start.effort) == []
    x0 = _state(start)
    assert np.all(np.abs(x0 - SCN.initial_state.mu0) < 5 * np.sqrt(np.diag(SCN.initial_state.sigma0)))
    measured = states.wait_for(1, where=lambda m: conv.ns_from_stamp(m.header.stamp) == stamp0)[0]
    np.testing.assert_array_equal(resp.initial_state, _state(measured))  # the answer names the measured y0
    assert resp.initial_state_in_distribution and 0 < resp.initial_state_distance < 5

    # commands are applied (zero-order hold) and the watchdog zeroes them when they stop
    pub = ros.node.create_publisher(Float64MultiArray, f"{NS}/effort_command", conv.SENSOR_QOS)
    stop = threading.Event()

    def drive():
        while not stop.is_set():
            pub.publish(conv.command_msg(np.array([3.0])))
            stop.wait(0.02)

    t = threading.Thread(target=drive, daemon=True)
    t.start()
    states.wait_for(3, where=lambda m: list(m.effort) == [3.0, 0.0])
    pub.publish(conv.command_msg(np.array([1.0, 2.0])))  # wrong length: rejected, not applied
    pub.publish(conv.command_msg(np.array([np.nan])))
    stop.set()
    t.join()
    last = conv.ns_from_stamp(states.last().header.stamp)
    states.wait_for(2, where=lambda m: list(m.effort) == [0.0, 0.0] and conv.ns_from_stamp(m.header.stamp) > last)
    wait_until(lambda: "watchdog: commands resumed" in plant.output() and
               plant.output().count("watchdog: no command") >= 2, 10, "watchdog log lines")
    assert "rejected command #2" in plant.output() or "rejected command #1" in plant.output()
    assert plant.stop() == 0, plant.output()


def test_lockstep_follows_commands_and_integrates_the_dynamics(ros):
    plant = start_node(ros, "plant", params={"mode": "lockstep", "command_timeout": 2.0})
    truth = ros.subscribe(JointState, f"{NS}/ground_truth", conv.SENSOR_QOS)
    pub = ros.node.create_publisher(Float64MultiArray, f"{NS}/effort_command", conv.SENSOR_QOS)
    rng = np.random.default_rng(0)
    sent: dict[int, float] = {}

    def answer(msg: JointState) -> None:  # act as the controller: one command per sample
        u = float(rng.uniform(-10, 10))
        sent[conv.ns_from_stamp(msg.header.stamp)] = u
        pub.publish(conv.command_msg(np.array([u])))

    ros.node.create_subscription(JointState, f"{NS}/joint_states", answer, conv.SENSOR_QOS)
    ros.wait_for_node("plant")
    wait_until(lambda: ros.node.count_subscribers(f"{NS}/effort_command") >= 1, 20, "plant subscription")
    # the first sample may predate discovery; the watchdog (2 s) then steps once with zero force
    truth.wait_for(150, timeout=30)
    rate = 100 / (truth.stamps[149] - truth.stamps[49])
    assert rate > 30, f"lockstep runs at {rate:.0f} samples/s, far faster than real time (10/s)"
    # a reset while the answer to the current sample is in flight: that stale answer is dropped
    for _ in range(3):
        n = len(truth)
        stamp0 = conv.ns_from_stamp(ros.call(ResetEpisode, f"{NS}/plant/reset", ResetEpisode.Request()).first_stamp)
        truth.wait_for(n + 30, timeout=30)
    msgs = truth.snapshot()
    plant_model = make_plant(SCN.plant.name, **dict(SCN.plant.params))
    checked = 0
    for a, b in zip(msgs[40:], msgs[41:]):
        sa, sb = conv.ns_from_stamp(a.header.stamp), conv.ns_from_stamp(b.header.stamp)
        assert sb - sa == DT_NS
        if not b.effort:  # episode start after a reset: no transition ends here
            continue
        u = np.array([b.effort[0]])
        assert sent[sa] == u[0], "the command answering sample k is applied over step k -> k+1"
        expect = simulate_step(plant_model, _state(a), u, SCN.dt)
        np.testing.assert_allclose(_state(b), expect, rtol=1e-8, atol=1e-9)
        checked += 1
    assert checked >= 180 and sum(not m.effort for m in msgs) >= 3 and stamp0 > 0
    # paced lockstep: commands still drive every step, but no faster than lockstep_max_rate
    set_params(ros, "plant", lockstep_max_rate=20.0)
    n = len(truth)
    truth.wait_for(n + 30, timeout=30)
    paced = 20 / (truth.stamps[n + 29] - truth.stamps[n + 9])
    assert 12 < paced < 21, f"paced lockstep runs at {paced:.1f} samples/s, want at most 20"
    assert plant.stop() == 0, plant.output()


def test_lockstep_does_not_outrun_a_lagging_recorder(ros):
    """Flow control: at most lockstep_max_lag samples past the recorder's acknowledgement; a
    silent recorder is stepped past after lockstep_recorder_timeout; a gone one not waited for."""
    lag = 20
    plant = start_node(ros, "plant", params={"mode": "lockstep", "command_timeout": 5.0, "lockstep_max_lag": lag,
                                             "lockstep_recorder_timeout": 2.0})
    truth = ros.subscribe(JointState, f"{NS}/ground_truth", conv.SENSOR_QOS)
    cmd = ros.node.create_publisher(Float64MultiArray, f"{NS}/effort_command", conv.SENSOR_QOS)
    ack = ros.node.create_publisher(UInt64MultiArray, f"{NS}/learner/recorded", conv.ACK_QOS)
    ros.node.create_subscription(JointState, f"{NS}/joint_states",
                                 lambda m: cmd.publish(conv.command_msg(np.array([1.0]))), conv.SENSOR_QOS)
    ros.wait_for_node("plant")
    wait_until(lambda: ros.node.count_subscribers(f"{NS}/effort_command") >= 1
               and ros.node.count_subscribers(f"{NS}/learner/recorded") >= 1, 20, "plant subscriptions")

    def index() -> int:
        return conv.ns_from_stamp(truth.last().header.stamp) // DT_NS

    def settled(seconds: float = 1.0) -> int:  # the index once no sample came for `seconds`
        last, since = -1, None
        while True:
            truth.wait_for(1, timeout=30)
            k = index()
            if k != last:
                last, since = k, time.monotonic()
            elif time.monotonic() - since > seconds:
                return k
            time.sleep(0.05)

    truth.wait_for(5, timeout=30)
    ack.publish(UInt64MultiArray())  # malformed: logged and ignored, the plant keeps running
    wait_until(lambda: "ignored a recorder acknowledgement: recorded acknowledgement without a stamp"
               in plant.output(), 10, "rejection log")
    k0 = index()  # the free-running plant may be a few samples further when the first ack arrives
    ack.publish(conv.recorded_msg(k0 * DT_NS, 1))
    held = settled(0.8)
    assert held >= k0 + lag + 1, (k0, held)
    for _ in range(2):  # held: acknowledging its newest sample lets it run exactly lag + 1 further
        ack.publish(conv.recorded_msg(held * DT_NS, 1))
        k0, held = held, settled(0.8)
        assert held == k0 + lag + 1, (k0, held)
    # a recorder that stays silent is stepped past, one step per timeout
    t0 = time.monotonic()
    truth.wait_for(1, timeout=10, where=lambda m: conv.ns_from_stamp(m.header.stamp) // DT_NS == held + 1)
    assert time.monotonic() - t0 < 4.0  # blocked ~0.8 s before t0, released at 2 s
    wait_until(lambda: "samples behind for 2 s: stepping anyway" in plant.output(), 10, "timeout warning")
    # the recorder goes away: free running again
    ros.node.destroy_publisher(ack)
    n = len(truth)
    truth.wait_for(n + 100, timeout=30)
    rate = 90 / (truth.stamps[n + 99] - truth.stamps[n + 9])
    assert rate > 30, f"lockstep without a recorder runs at {rate:.0f} samples/s"
    assert plant.stop() == 0, plant.output()


def test_noise_sigma_and_kind_change_at_run_time(ros):
    plant = start_node(ros, "plant", params={"real_time_factor": 10.0, "noise.std": 0.01})
    states = ros.subscribe(JointState, f"{NS}/joint_states", conv.SENSOR_QOS)
    truth = ros.subscribe(JointState, f"{NS}/ground_truth", conv.SENSOR_QOS)
    ros.wait_for_node("plant")
    states.wait_for(160, timeout=30)
    eps = eps_pairs(states.snapshot()[-150:], truth.snapshot())
    # 150 samples x 4 states of N(0, 0.01^2): relative s.e. of the variance sqrt(2/600) = 6 %
    assert eps.shape[0] >= 140 and abs(eps.var() / 0.01**2 - 1) < 0.3

    results = set_params(ros, "plant", noise__std=0.05)
    assert results[0].successful, results[0].reason
    n = len(states)
    states.wait_for(n + 160, timeout=30)
    eps = eps_pairs(states.snapshot()[n + 5:], truth.snapshot())
    assert abs(eps.var() / 0.05**2 - 1) < 0.3, eps.var()

    # invalid changes are refused with a reason and leave the plant running
    bad = set_params(ros, "plant", noise__kind="bogus")
    assert not bad[0].successful and "one of" in bad[0].reason
    bad = set_params_atomically(ros, "plant", noise__kind="salt_pepper", noise__location=0.01)  # a < sigma
    assert not bad.successful and "salt_pepper" in bad.reason
    ok = set_params_atomically(ros, "plant", noise__kind="salt_pepper", noise__location=0.2)
    assert ok.successful, ok.reason
    n = len(states)
    states.wait_for(n + 160, timeout=30)
    eps = eps_pairs(states.snapshot()[n + 5:], truth.snapshot())
    values = np.unique(np.round(eps, 9))
    assert set(values) <= {-0.2, 0.0, 0.2}, "salt-and-pepper noise takes the values 0 and +-a"
    assert plant.stop() == 0, plant.output()


def test_start_up_parameters_an_integer_double_is_read_as_a_double_and_bad_values_fail_in_one_line(ros, tmp_path):
    """`-p command_timeout:=2` (an integer for a double) works, with a warning; a string for a
    double, a value out of range or a missing or invalid scenario file ends the node with code 2
    and one error line naming the parameter."""
    from rcl_interfaces.msg import ParameterType
    from rcl_interfaces.srv import GetParameters

    broken = tmp_path / "broken.yaml"
    broken.write_text("name: broken\nhorizon: -3\n")
    plant = start_node(ros, "plant", params={"mode": "lockstep", "command_timeout": 2, "lockstep_max_rate": 20})
    ros.wait_for_service(f"{NS}/plant/get_parameters")
    got = ros.call(GetParameters, f"{NS}/plant/get_parameters",
                   GetParameters.Request(names=["command_timeout", "lockstep_max_rate"])).values
    assert [(v.type, v.double_value) for v in got] == [(ParameterType.PARAMETER_DOUBLE, 2.0),
                                                       (ParameterType.PARAMETER_DOUBLE, 20.0)]
    assert "parameter command_timeout: integer 2 read as 2.0" in plant.output(), plant.output()
    # at run time a wrong type is rejected with the reason (rclpy's static typing), the value kept
    answer = set_params(ros, "plant", command_timeout=3)[0]
    assert not answer.successful and "type" in answer.reason.lower(), answer.reason
    assert plant.alive()
    assert plant.stop() == 0, plant.output()
    for bad, text in (({"command_timeout": "soon"},
                       "/pilco/plant: parameter command_timeout must be of type double; got 'soon' (string)"),
                      ({"real_time_factor": 1000.0}, "/pilco/plant: parameter real_time_factor: "),
                      ({"scenario": str(tmp_path / "missing.yaml")},
                       f"/pilco/plant: parameter scenario '{tmp_path / 'missing.yaml'}': [Errno 2] No such file"),
                      ({"scenario": str(broken)}, f"/pilco/plant: parameter scenario '{broken}': broken.yaml: ")):
        node = start_node(ros, "plant", "bad_plant", params=bad)
        wait_until(lambda: not node.alive(), 30, "the node to exit")
        out = node.output()
        assert node.proc.returncode == 2 and text in out and "Traceback" not in out, out


RIG = '''
from dataclasses import dataclass

import numpy as np

from ros2_pilco.core.sim.plants import Plant


@dataclass(frozen=True)
class Rig(Plant):
    """A mass m on a spring k with damper c, pushed by u: m x'' = u - k x - c x'."""

    m: float = 2.0
    k: float = 1.0
    c: float = 0.5

    def derivatives(self, t, x, u):
        return np.array([x[1], (u[0] - self.k * x[0] - self.c * x[1]) / self.m])
'''


def _rig_scenario(folder, model: str):
    """A user's scenario beside the user's model, both outside the package."""
    import yaml

    text = f"""
name: spring_rig
plant:
  name: spring_rig
  model: {model}
  params: {{m: 2.0, k: 4.0, c: 0.5}}
  state_names: [pos, vel]
  control_dim: 1
  joints:
    - {{name: rig_slider, position: pos, velocity: vel}}
  actuated: [rig_slider]
  max_effort: [3.0]
dt: 0.1
horizon: 30
initial_state: {{mean: [0.0, 0.0], std: [0.01, 0.01]}}
cost: {{type: target, width: 0.25, target: [0.5, 0.0], weights: [1.0, 0.0]}}
controller: {{type: linear, u_max: 3.0}}
success: {{target: [0.5, null], tolerance: [0.05, null]}}
"""
    path = folder / "spring_rig.yaml"
    path.write_text(text)
    assert yaml.safe_load(path.read_text())["plant"]["model"] == model
    return path


def test_a_users_own_plant_runs_from_a_scenario_file_outside_the_package(ros, tmp_path):
    """The user's model (file.py:Class beside the scenario, then module:Class from the Python
    path) simulated by the unchanged plant node: the scenario's joints on joint_states, the
    model's dynamics, and the scenario's actuator limit on every command."""
    from scipy.linalg import expm

    folder = tmp_path / "my_lab"  # not in the package, not on the path of the test process
    folder.mkdir()
    (folder / "my_rig.py").write_text(RIG)
    a, b = np.array([[0.0, 1.0], [-2.0, -0.25]]), np.array([0.0, 0.5])  # k/m = 2, c/m = 0.25, 1/m
    m = expm(np.block([[a, b[:, None]], [np.zeros((1, 3))]]) * 0.1)
    for i, (model, env) in enumerate((("my_rig.py:Rig", None), ("my_rig:Rig", {"PYTHONPATH": str(folder)}))):
        scenario = _rig_scenario(folder, model)
        plant = ros.start(f"rig{i}", "--ros-args", "-r", f"__ns:={NS}", "-p", f"scenario:={scenario}",
                          "-p", "mode:=lockstep", "-p", "command_timeout:=2.0",
                          python_module="ros2_pilco.nodes.plant", extra_env=env)
        truth = ros.subscribe(JointState, f"{NS}/ground_truth", conv.SENSOR_QOS)
        pub = ros.node.create_publisher(Float64MultiArray, f"{NS}/effort_command", conv.SENSOR_QOS)
        commands = [1.0, -2.0, 1e6, 2.5]  # 1e6: clamped to max_effort 3.0
        sub = ros.node.create_subscription(
            JointState, f"{NS}/joint_states",
            lambda msg: pub.publish(conv.command_msg(np.array([commands[(conv.ns_from_stamp(msg.header.stamp)
                                                                         // DT_NS) % 4]]))), conv.SENSOR_QOS)
        wait_until(lambda: ros.node.count_subscribers(f"{NS}/effort_command") >= 1, 30, "the plant's subscription")
        msgs = truth.wait_for(60, timeout=60)
        assert all(list(msg.name) == ["rig_slider"] for msg in msgs)
        checked = 0
        for p, q in zip(msgs[5:], msgs[6:]):
            if not q.effort or conv.ns_from_stamp(q.header.stamp) - conv.ns_from_stamp(p.header.stamp) != DT_NS:
                continue
            u = q.effort[0]
            assert abs(u) <= 3.0
            x = np.array([p.position[0], p.velocity[0]])
            np.testing.assert_allclose([q.position[0], q.velocity[0]], m[:2, :2] @ x + m[:2, 2] * u, rtol=1e-7,
                                       atol=1e-9)
            checked += 1
        assert checked >= 40 and any(msg.effort and msg.effort[0] == 3.0 for msg in msgs)
        assert "command clamped to the actuator limit max_effort [3.0]" in plant.output()
        assert "plant spring_rig from scenario 'spring_rig'" in plant.output()
        ros.node.destroy_subscription(sub)
        ros.unsubscribe(truth)
        assert plant.stop() == 0, plant.output()


def test_the_plants_actuator_limit_is_read_only_and_may_only_be_tightened(ros, tmp_path):
    from tests.ros.node_helpers import set_params

    plant = start_node(ros, "plant", params={"mode": "lockstep", "command_timeout": 2.0, "max_effort": [4.0]})
    truth = ros.subscribe(JointState, f"{NS}/ground_truth", conv.SENSOR_QOS)
    pub = ros.node.create_publisher(Float64MultiArray, f"{NS}/effort_command", conv.SENSOR_QOS)
    ros.node.create_subscription(JointState, f"{NS}/joint_states",
                                 lambda msg: pub.publish(conv.command_msg(np.array([-1e6]))), conv.SENSOR_QOS)
    msgs = truth.wait_for(20, timeout=60, where=lambda m: len(m.effort) and m.effort[0] != 0.0)
    assert all(m.effort[0] == -4.0 for m in msgs)  # tightened from the scenario's 10 N to 4 N
    res = set_params(ros, "plant", max_effort=[1e6])[0]
    assert not res.successful and "read-only" in res.reason
    from rcl_interfaces.srv import ListParameters

    names = ros.call(ListParameters, f"{NS}/plant/list_parameters", ListParameters.Request()).result.names
    assert "max_effort" in names and "u_max" not in names  # no run-time limit that could be raised
    assert plant.stop() == 0, plant.output()
    loose = start_node(ros, "plant", "loose_plant", params={"max_effort": [20.0]})
    wait_until(lambda: not loose.alive(), 30, "the node to exit")
    out = loose.output()
    assert loose.proc.returncode == 2 and "Traceback" not in out, out
    assert ("/pilco/plant: parameter max_effort: max_effort [20.0] is above the scenario's plant.max_effort [10.0] "
            "at control(s) [0]: a parameter may only tighten the actuator limit") in out, out
