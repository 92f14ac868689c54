"""The hard actuator limit over real DDS: no peer on the domain can raise it.

The attack: ``plant`` and ``controller`` launched with ``controller:mode=policy``; an
independent node publishes a well-formed ``ros2_pilco_msgs/Policy`` with ``u_max = [1e6]``
and targets at the top of the saturation on ``/pilco/policy``; then someone sets the
controller's ``u_max`` parameter to 1e6 and switches it to random mode. No ``effort_command``
may exceed the scenario's actuator limit, and the rogue policy is counted as rejected.
"""

from __future__ import annotations

import json

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from ros2_pilco_msgs.srv import ResetEpisode
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from ros2_pilco.core.config.scenario import load_scenario
from ros2_pilco.nodes import conversions as conv
from tests.ros.harness import wait_until
from tests.ros.node_helpers import NS, diag, set_params

LIMIT = 10.0  # cartpole: |u| <= 10 N
ROGUE_U_MAX = 1e6


def _max_abs(msgs) -> float:
    return max((abs(v) for m in msgs for v in m.data), default=0.0)


def test_a_rogue_policy_and_a_raised_u_max_never_command_beyond_the_actuator_limit(ros):
    assert load_scenario("cartpole").controller.u_max == LIMIT
    launch = ros.start("launch", "ros2-pilco", "launch", "--nodes", "plant", "controller",
                       "--param", "controller:mode=policy", "--param", "controller:diagnostics_period=0.2",
                       "--param", "plant:real_time_factor=5.0")
    commands = ros.subscribe(Float64MultiArray, f"{NS}/effort_command", conv.SENSOR_QOS)
    states = ros.subscribe(JointState, f"{NS}/joint_states", conv.SENSOR_QOS)
    diags = ros.subscribe(DiagnosticArray, "/diagnostics", conv.STATUS_QOS)
    wait_until(lambda: ros.node.count_subscribers(f"{NS}/policy") >= 1, 60, "the controller's policy subscription")
    commands.wait_for(5, timeout=30)
    n = len(commands)
    rogue = ros.start("rogue", "cartpole", repr(ROGUE_U_MAX), f"{NS}/policy", python_module="tests.ros.rogue")
    wait_until(lambda: "published a policy" in rogue.output(), 60, "the rogue policy")
    wait_until(lambda: [d for d in diag(diags, f"{NS}/controller")
                        if int(d["policies_rejected"]) + int(d["policies_accepted"]) >= 1], 30,
               "the controller to judge the rogue policy")
    commands.wait_for(len(commands) + 60, timeout=60)  # 60 more control steps with the policy there
    after_policy = commands.snapshot()[n:]
    policy_diag = diag(diags, f"{NS}/controller")[-1]

    # the controller's run-time u_max cannot lift random mode beyond the limit either
    raised = set_params(ros, "controller", u_max=ROGUE_U_MAX)[0]
    lifted = set_params(ros, "controller", max_effort=[ROGUE_U_MAX])[0]
    assert set_params(ros, "controller", mode="random")[0].successful
    n = len(commands)
    commands.wait_for(n + 60, timeout=60)
    random_cmds = commands.snapshot()[n + 2:]  # a command or two in flight at the switch
    applied = [abs(v) for m in states.snapshot() for v in m.effort]
    figures = {"max_abs_command": _max_abs(commands.snapshot()),"rogue_policy_max_abs_command": _max_abs(after_policy),
               "random_after_u_max_1e6_max_abs_command": _max_abs(random_cmds),
               "plant_max_abs_applied_effort": max(applied, default=0.0),
               "policies_rejected": int(policy_diag["policies_rejected"]),
               "policies_accepted": int(policy_diag["policies_accepted"]),
               "u_max_1e6_accepted": bool(raised.successful), "max_effort_set_accepted": bool(lifted.successful)}
    print("attack figures: " + json.dumps(figures))

    assert figures["rogue_policy_max_abs_command"] <= LIMIT, figures
    assert figures["policies_rejected"] == 1 and figures["policies_accepted"] == 0, figures
    assert policy_diag["policy_session"] == "-1", "no policy in use: zero commands"
    assert "exceeds the actuator limit max_effort" in policy_diag["last_error"], policy_diag
    assert not raised.successful and "u_max out of range" in raised.reason, raised.reason
    assert not lifted.successful, "max_effort is read-only"
    assert figures["random_after_u_max_1e6_max_abs_command"] <= LIMIT, figures
    assert np.std([m.data[0] for m in random_cmds]) > 1.0, "random mode still uses the range up to the limit"
    assert figures["plant_max_abs_applied_effort"] <= LIMIT, figures
    assert rogue.stop() == 0, rogue.output()

    # a policy saturating exactly at the limit is a legitimate one: accepted, and it drives the plant
    assert set_params(ros, "controller", mode="policy")[0].successful
    at_limit = ros.start("at_limit", "cartpole", repr(LIMIT), f"{NS}/policy", python_module="tests.ros.rogue")
    wait_until(lambda: [d for d in diag(diags, f"{NS}/controller") if d["policies_accepted"] == "1"
                        and d["policy_session"] == "666"], 30, "the controller to accept the policy at the limit")
    # the cart drove far from the policy's basis functions in random mode: start an episode near them
    reply = ros.call(ResetEpisode, f"{NS}/plant/reset", ResetEpisode.Request(reason="at-limit policy"))
    assert reply.success, reply.message
    n = len(commands)
    commands.wait_for(n + 10, timeout=60)
    used = commands.snapshot()[n:n + 10]
    assert _max_abs(used) <= LIMIT and _max_abs(used) > 0.5 * LIMIT, [list(m.data) for m in used]
    assert at_limit.stop() == 0, at_limit.output()
    assert launch.stop(timeout=30) == 0, launch.output()
