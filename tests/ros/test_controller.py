"""Controller node over real DDS: modes, policy acceptance/rejection, bad states, latency, no JAX."""

from __future__ import annotations

import math

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from ros2_pilco_msgs.msg import Policy as PolicyMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from ros2_pilco.core.config.scenario import load_scenario
from ros2_pilco.core.learning.session import initial_policy
from ros2_pilco.nodes import conversions as conv
from tests.ros.harness import wait_until
from tests.ros.node_helpers import NS, diag, joint_state, set_params, start_node

SCN = load_scenario("cartpole")
JM = conv.JointMap.for_scenario(load_scenario("cartpole"))
SEED = 1234
U_MAX = 7.5


class Loop:
    """Probe side of the control loop: send one JointState, get the one command it causes."""

    def __init__(self, ros):
        self.pub = ros.node.create_publisher(JointState, f"{NS}/joint_states", conv.SENSOR_QOS)
        self.cmds = ros.subscribe(Float64MultiArray, f"{NS}/effort_command", conv.SENSOR_QOS)
        self.k = 0

    def step(self, msg: JointState) -> np.ndarray:
        n = len(self.cmds)
        self.pub.publish(msg)
        return np.asarray(self.cmds.wait_for(n + 1, timeout=10)[n].data)

    def state(self, y: np.ndarray) -> np.ndarray:
        self.k += 1
        return self.step(conv.joint_state_msg(JM, y, self.k * 100_000_000, None))


def test_modes_policy_validation_bad_states_and_diagnostics(ros):
    rng = np.random.default_rng(5)
    good = initial_policy(SCN, rng)  # GP controller (Eq. 4-1) on [x, x_dot, theta_dot, sin, cos]
    latched = ros.node.create_publisher(PolicyMsg, f"{NS}/policy", conv.LATCHED_QOS)
    latched.publish(conv.policy_msg(good, session=1, trial=3))  # before the controller exists
    ctrl = start_node(ros, "controller", params={"seed": SEED, "u_max": U_MAX, "latency_log_period": 1.0,
                                                 "diagnostics_period": 0.2})
    diags = ros.subscribe(DiagnosticArray, "/diagnostics", conv.STATUS_QOS)
    loop = Loop(ros)
    ros.wait_for_node("controller")
    wait_until(lambda: ros.node.count_subscribers(f"{NS}/joint_states") >= 1, 20, "controller subscription")
    wait_until(lambda: "policy accepted: session 1 trial 3" in ctrl.output(), 20, "late-joiner policy")

    ys = rng.normal(size=(12, 4)) * [0.5, 1.0, 2.0, 3.0]
    # zero mode (default)
    assert all(np.array_equal(loop.state(y), [0.0]) for y in ys[:3])
    # random mode reproduces the seeded uniform stream
    assert set_params(ros, "controller", mode="random")[0].successful
    ref = np.random.default_rng(SEED)
    for y in ys:
        np.testing.assert_array_equal(loop.state(y), ref.uniform(-U_MAX, U_MAX, size=1))
    # policy mode: u = S(pi(features(y))) of the late-joined policy
    assert set_params(ros, "controller", mode="policy")[0].successful
    for y in ys:  # equal up to rounding: the message carries the policy's arrays, the controller rebuilds it
        np.testing.assert_allclose(loop.state(y), good.action(y), rtol=1e-9, atol=1e-9)
    assert not set_params(ros, "controller", mode="banana")[0].successful

    # invalid policies are rejected and the last good one is kept
    wrong = conv.policy_msg(good, session=2, trial=0)
    wrong.state_dim = 3
    nan = conv.policy_msg(good, session=2, trial=1)
    nan.arrays[1].data[0] = math.nan
    short = conv.policy_msg(good, session=2, trial=2)
    short.arrays[0].data = short.arrays[0].data[:-1]
    for i, m in enumerate((wrong, nan, short)):  # depth-1 topic: one at a time
        latched.publish(m)
        wait_until(lambda: ctrl.output().count("(keeping session 1 trial 3)") > i, 10, f"rejection {i}")
    for y in ys[:4]:
        np.testing.assert_allclose(loop.state(y), good.action(y), rtol=1e-9, atol=1e-9)

    # malformed / non-finite states: zero command, counted
    names = list(JM.joint_names)
    bad_states = [joint_state(["a", "b"], [0, 0], [0, 0]),
                  joint_state(names, [0.0], [0, 0]),
                  joint_state(names, [0.0, math.nan], [0, 0]),
                  joint_state(names, [0, 0], [math.inf, 0])]
    assert all(np.array_equal(loop.step(m), [0.0]) for m in bad_states)
    # joints in another order are fine (matched by name)
    y = ys[0]
    swapped = joint_state(names[::-1], [y[3], y[0]], [y[2], y[1]])
    np.testing.assert_allclose(loop.step(swapped), good.action(y), rtol=1e-9)

    d = wait_until(lambda: [v for v in diag(diags, f"{NS}/controller") if v["rejected_states"] == "4"],
                   10, "diagnostics with 4 rejected states")[-1]
    assert d["mode"] == "policy" and d["policy_session"] == "1" and d["policy_trial"] == "3"
    assert d["policies_rejected"] == "3" and d["policies_accepted"] == "1"
    assert d["jax_loaded"] == "False"
    # measured and reported (speed is a benchmark's business, not a wall-clock limit here)
    assert 0 < float(d["latency_callback_ms_mean"]) <= float(d["latency_callback_ms_max"]) < float("inf")
    assert float(d["latency_recv_to_pub_ms_mean"]) > 0
    assert "jax loaded: False" in ctrl.output()
    assert ctrl.stop() == 0, ctrl.output()
